"""Keyframe refinement: ICP-style rounds on the fused keyframe model (point-to-plane + the photometric
term against the last keyframe, Levenberg–Marquardt in ``direct.align``), the 1-D spin scan of a
low-texture symmetric object (print images, ``print_image``), and 3DGS render-and-compare on
keyframes of low geometric complexity (``splat.keyframes``). A mixin of ``OnlineTracker``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from gtr.geometry import geodesic_deg, invert_pose, project, transform_points
from gtr.lie import angle_about
from gtr.results import FLAG_DENSE, FLAG_GS_REFINED, FLAG_GS_REJECTED, FLAG_ICP_REJECTED, FLAG_LOST, FLAG_SPIN_SCANNED
from gtr.tracking.direct import (GeometricTarget, PhotometricTarget, align, blind_rotation_axis, drop_static_samples,
                                 spin_scan, unobservable_anchor)
from gtr.tracking.object_model import (ObjectModel, associate, denoised_depth, frame_cloud, geometric_complexity,
                                      revolution_share)
from gtr.tracking.print_image import mask_box, print_image, static_background
from gtr.tracking.state import Keyframe, TrackedFrame


class KeyframeRefinement:
    """The refinement stage of ``OnlineTracker``."""

    def _refine(self, frame: TrackedFrame, pose: np.ndarray) -> np.ndarray:
        """ICP-style rounds on the keyframe model — associate at the current estimate, then one joint
        photometric (against the last keyframe) + point-to-plane Levenberg–Marquardt — from ``pose``.

        Correspondences are re-found only between rounds, not inside the solver, so that directions the
        geometry cannot see are not dragged by the partial view's boundary; implausible corrections
        are rejected. On a frame the dense matcher tracked, a round before the last is repeated
        (``refine_repeat_rounds``) while the pose still moves in it — a coarse pose degrees off (dense
        matches dragged by a hand's edge) needs more than one association — except where the geometry is
        blind to a spin the model revolves about.
        """
        frame.cloud = frame_cloud(frame.depth_m, self.K, frame.mask, self.config.voxel_m)
        return self._refine_against(frame, pose, self.model, self.keyframes[-1])

    def _refine_against(self, frame: TrackedFrame, pose: np.ndarray, model: ObjectModel, keyframe: Keyframe,
                        drop_static: bool = False) -> np.ndarray:
        """The refinement of :meth:`_refine` against a given model and photometric keyframe; ``drop_static``:
        without the keyframe samples the frame repeats at the same pixel, textured frames too."""
        cfg = self.config
        points = np.asarray(frame.cloud.points)
        if len(model) < 50 or len(points) < 50:
            return pose
        # Low texture: the image term would mostly see appearance that stays put (shading, highlights,
        # shadows) and vote for "still", unless those samples are dropped (static_appearance_tol) —
        # then it is used on low-texture frames, lost or not (image_term_low_texture).
        # Lost (textured): no texture evidence supports the start, so the image term would only pull toward "still".
        # Optionally (image_term_max_complexity) none against a keyframe of rich geometry either, while the last
        # refinement's geometry saw every rotation: on a plain print the "texture" is shading, which the image
        # term follows while the geometry alone holds the pose (a symmetric object's spin needs the image).
        if frame.low_texture:
            use_image = cfg.image_term_low_texture
        else:
            geometry_holds = 0 < cfg.image_term_max_complexity < keyframe.geometric_complexity \
                and not self._spin_blind
            use_image = not frame.flags & FLAG_LOST and not geometry_holds
        photometric = keyframe.photometric if use_image else None
        if photometric is not None and (frame.low_texture or drop_static) and cfg.static_appearance_tol > 0:
            photometric = drop_static_samples(photometric, frame.photo_image, cfg.static_appearance_tol)
        # Low texture on a symmetric object: its spin comes from a 1-D search over the samples that changed.
        scan_target = None
        # A textured lost frame has no correspondence answer either, and at the start (a short pose history)
        # no motion to coast on: the print is the only evidence left of the blind rotation.
        scanned = frame.low_texture or (bool(frame.flags & FLAG_LOST) and len(self.history) < cfg.spin_scan_lost)
        if scanned and cfg.spin_scan_deg > 0 and cfg.static_appearance_tol > 0:
            scan_target = drop_static_samples(keyframe.photometric, frame.photo_image, cfg.static_appearance_tol)
        corners = np.asarray(model.cloud.get_axis_aligned_bounding_box().get_box_points())
        refined, blind_axis = pose, None
        # Dense matches on low texture can drag the coarse pose degrees off (a hand's edge); query-point
        # tracks leave it within a fraction of one, where more rounds only follow the depth noise.
        round_index, repeats = 0, cfg.refine_repeat_rounds if frame.flags & FLAG_DENSE else 0
        while round_index < len(cfg.icp_distances_m):
            gate = cfg.icp_distances_m[round_index]
            frame_idx, model_idx, fitness = associate(points, model, refined, gate)
            if fitness < cfg.icp_min_fitness or len(frame_idx) < 10:
                frame.flags |= FLAG_ICP_REJECTED
                return pose
            geometric = GeometricTarget(points[frame_idx], model.points[model_idx], model.normals[model_idx])
            # A lost frame's start is the motion prediction: hold it firmly where geometry is blind
            # (lost_anchor = unobservable), or in every direction (all).
            lost = bool(frame.flags & FLAG_LOST)
            anchor = cfg.anchor_points_lost if lost and cfg.lost_anchor == "all" else cfg.anchor_points
            blind = unobservable_anchor(refined, geometric, cfg.anchor_points_lost, cfg.geometric_sigma_m,
                                        cfg.lost_observable_ratio, cfg.lost_observable_ratio_translation) \
                if lost and cfg.lost_anchor == "unobservable" else None
            # Coarse-to-fine image levels in the first round; later rounds only polish at the finest.
            levels = cfg.photometric_blur_px if round_index == 0 else cfg.photometric_blur_px[-1:]
            image_target = photometric
            if frame.low_texture and photometric is not None and cfg.static_appearance_tol > 0:
                # Few informative samples: blurred, the static appearance around them takes over again.
                levels = cfg.photometric_blur_px[-1:]
                if round_index == 0 and len(cfg.icp_distances_m) > 1:
                    image_target = None  # geometry first: a shift left in the start would read as spin
            last_round = round_index == len(cfg.icp_distances_m) - 1
            if last_round:  # after a geometric round: a shift left in the start would read as spin
                axis = blind_rotation_axis(refined, geometric, cfg.lost_observable_ratio)
                frame.spin_blind = axis is not None
                blind_axis = axis
                scannable = axis is not None and scan_target is not None \
                    and len(scan_target) >= cfg.spin_scan_min_samples
                if scannable:
                    frame.blind_axis = axis[0]
                if scannable and self._revolves(model, refined, axis):  # a box face-on: no spin to read
                    target, image, reference = self._spin_comparison(frame, refined, axis, keyframe, scan_target)
                    gain = cfg.spin_scan_min_gain if reference is None else cfg.spin_print_min_gain
                    static = _static_angle_deg(refined, keyframe if reference is None else reference, axis)
                    refined, answer = spin_scan(refined, self.K, target, image, axis, cfg.spin_scan_deg,
                                                cfg.spin_scan_step_deg, cfg.photometric_blur_px[-1], gain,
                                                cfg.spin_scan_min_distinct, static,
                                                cfg.spin_scan_static_exclusion_deg)
                    if answer is not None:
                        frame.flags |= FLAG_SPIN_SCANNED
                    if answer is not None and cfg.spin_scan_holds and blind is None:
                        # the align after it sees the static appearance again: the blind rotation stays
                        blind = unobservable_anchor(refined, geometric, cfg.anchor_points_lost,
                                                    cfg.geometric_sigma_m, cfg.lost_observable_ratio,
                                                    cfg.lost_observable_ratio_translation)
            result = align(refined, self.K, image_target, frame.photo_image, geometric, cfg.geometric_sigma_m,
                           levels, cfg.refine_iterations, anchors_obj=corners, anchor_points=anchor,
                           blind_anchor=blind)
            step_deg = geodesic_deg(result.ob_in_cam[:3, :3], refined[:3, :3])
            step_m = np.linalg.norm(result.ob_in_cam[:3, 3] - refined[:3, 3])
            moved = not last_round and (step_deg > cfg.refine_repeat_deg or step_m > cfg.refine_repeat_m)
            refined = result.ob_in_cam
            if moved and repeats > 0 and not self._spins_freely(model, refined, geometric):
                repeats -= 1  # still moving: associate again at this gate (the start was far off)
                continue
            round_index += 1
        retry = cfg.static_retry_spin_deg > 0 and not drop_static and photometric is not None \
            and not frame.low_texture and blind_axis is not None
        turned = abs(spin_turn_deg(refined, pose, blind_axis[0])) if retry else 0.0
        if retry and turned > cfg.static_retry_spin_deg:
            # The tracked points set the spin; the image term may have turned it back toward appearance fixed
            # to the camera (a glossy bottle's highlight, its shading: development text bottles s1030, s1048,
            # s1058). Without those samples the print alone answers: kept where it turns less than half as far.
            kept = (frame.flags, frame.spin_blind, frame.blind_axis)
            retried = self._refine_against(frame, pose, model, keyframe, drop_static=True)
            if abs(spin_turn_deg(retried, pose, blind_axis[0])) < 0.5 * turned:
                return retried
            frame.flags, frame.spin_blind, frame.blind_axis = kept
        correction_deg = geodesic_deg(refined[:3, :3], pose[:3, :3])
        correction_m = np.linalg.norm(refined[:3, 3] - pose[:3, 3])
        if correction_deg > cfg.icp_max_correction_deg or correction_m > cfg.icp_max_correction_m:
            frame.flags |= FLAG_ICP_REJECTED
            return pose
        return refined

    def _spins_freely(self, model: ObjectModel, pose: np.ndarray, geometric: GeometricTarget) -> bool:
        """Whether the geometry at ``pose`` is blind to a rotation the model is symmetric about (a can's
        spin): more association rounds would only let that spin follow the partial view's boundary. A box
        seen face-on is blind about its face normal too, but its faces' edges do say where it is."""
        axis = blind_rotation_axis(pose, geometric, self.config.lost_observable_ratio)
        return axis is not None and self._revolves(model, pose, axis)

    def _revolves(self, model: ObjectModel, pose: np.ndarray, axis: tuple[np.ndarray, np.ndarray]) -> bool:
        """Whether the model is a surface of revolution about the blind ``axis`` (camera frame) at ``pose``
        (``spin_scan_min_revolution``): the spin scan reads a symmetric object's spin from its print; a box
        seen face-on is blind about its face normal too, and there the scan only follows the print's shading."""
        need = self.config.spin_scan_min_revolution
        if need <= 0:
            return True
        rotation, translation = pose[:3, :3], pose[:3, 3]
        axis_obj = (rotation.T @ axis[0], rotation.T @ (axis[1] - translation))
        return revolution_share(model, axis_obj) >= need

    def _spin_comparison(self, frame: TrackedFrame, pose: np.ndarray, axis: tuple[np.ndarray, np.ndarray],
                         keyframe: Keyframe, plain: PhotometricTarget
                         ) -> tuple[PhotometricTarget, np.ndarray, Keyframe | None]:
        """What the spin scan compares: the frame's print image with the print-image samples of a keyframe
        turned ``spin_scan_gap_deg`` back (against a wider gap a small lag per frame cannot hide in the
        scan's resolution) when print images apply, else ``plain`` with the frame's image; and that
        keyframe (None for plain images)."""
        cfg = self.config
        if cfg.spin_print_frames <= 0 or keyframe is not self.keyframes[-1]:
            return plain, frame.photo_image, None
        printed = self._print_image(frame, pose, axis)
        reference = self._spin_reference(pose)
        if printed is None or reference.spin_target is None:
            return plain, frame.photo_image, None
        return drop_static_samples(reference.spin_target, printed, cfg.spin_print_static_tol), printed, reference

    def _print_image(self, frame: TrackedFrame, pose: np.ndarray, axis: tuple[np.ndarray, np.ndarray]
                     ) -> np.ndarray | None:
        """The frame's print image against the median of the last ``spin_print_frames`` keyframes, each
        shifted so that a point of the spin axis (camera frame, at ``pose``) lands where it does in the
        frame; None unless enough keyframes kept their grey image and each differs from ``pose`` by a
        rotation about the axis (off-axis part under 3°: only a pure spin keeps the shading in place)."""
        count = self.config.spin_print_frames
        recent = [kf for kf in self.keyframes[-count:] if kf.gray is not None]
        if len(recent) < max(3, count // 2):
            return None
        direction, on_axis_cam = axis
        for kf in recent:
            rotvec = Rotation.from_matrix(pose[:3, :3] @ kf.ob_in_cam[:3, :3].T).as_rotvec()
            if np.degrees(np.linalg.norm(rotvec - (rotvec @ direction) * direction)) > 3.0:
                return None
        box = mask_box(frame.mask)
        if box is None:
            return None
        on_axis_obj = transform_points(invert_pose(pose), on_axis_cam[None])
        centre = project(on_axis_cam[None], self.K)[0]
        shifts = [centre - project(transform_points(kf.ob_in_cam, on_axis_obj), self.K)[0] for kf in recent]
        background = static_background([kf.gray for kf in recent] + [frame.gray], shifts + [np.zeros(2)], box)
        frame.print_image = print_image(frame.gray, background, box, self.config.normalise_sigma_px)
        return frame.print_image

    def _spin_reference(self, pose: np.ndarray) -> Keyframe:
        """The latest of the last ``spin_scan_lookback`` keyframes turned at least ``spin_scan_gap_deg``
        from ``pose``, else the last keyframe."""
        cfg = self.config
        if cfg.spin_scan_gap_deg > 0:
            for kf in reversed(self.keyframes[-cfg.spin_scan_lookback:]):
                if geodesic_deg(kf.ob_in_cam[:3, :3], pose[:3, :3]) >= cfg.spin_scan_gap_deg:
                    return kf
        return self.keyframes[-1]

    def _frame_complexity(self, frame: TrackedFrame) -> float:
        """Geometric complexity (mean local curvature) of the frame's masked depth, measured on the depth under
        a bilateral filter ``complexity_smoothing_m`` wide on the object (0: the raw depth, the paper's measure)."""
        cfg = self.config
        if frame.cloud is None:
            frame.cloud = frame_cloud(frame.depth_m, self.K, frame.mask, cfg.voxel_m)
        if cfg.complexity_smoothing_m <= 0:
            return geometric_complexity(frame.cloud, cfg.complexity_radius_m)
        smoothed = denoised_depth(frame.depth_m, frame.mask, self.K, cfg.complexity_smoothing_m)
        return geometric_complexity(frame_cloud(smoothed, self.K, frame.mask, cfg.voxel_m), cfg.complexity_radius_m)

    def _refine_splat(self, frame: TrackedFrame, pose: np.ndarray) -> np.ndarray:
        """3DGS render-and-compare of a new keyframe against the earlier keyframes' Gaussians."""
        refined, result, accepted = self.splats.refine(frame.rgb, frame.depth_m, frame.mask, pose)
        if result is not None:
            frame.flags |= FLAG_GS_REFINED if accepted else FLAG_GS_REJECTED
        return refined


def _static_angle_deg(pose: np.ndarray, keyframe: Keyframe, axis: tuple[np.ndarray, np.ndarray]) -> float:
    """The spin-scan angle (degrees about the camera-frame ``axis`` direction, applied on the left of
    ``pose``) that turns the frame back to ``keyframe``'s angle about the axis: where a symmetric object's
    appearance fixed to the camera (shading, highlights, the silhouette) lines up with the keyframe's."""
    return -spin_turn_deg(pose, keyframe.ob_in_cam, axis[0])


def spin_turn_deg(pose: np.ndarray, start: np.ndarray, direction: np.ndarray) -> float:
    """The turn (degrees, signed) from ``start`` to ``pose`` about the camera-frame unit ``direction``."""
    return float(np.degrees(angle_about(pose[:3, :3] @ start[:3, :3].T, direction)))
