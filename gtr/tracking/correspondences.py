"""Correspondences to the last keyframe and the robust pose from them: the query-point tracker (rich
texture) or the dense matcher (low texture), lifted to 3D by depth, then the TEASER++-style
registration (``registration.register``) with the motion checks (prefer a moving cluster, distrust
a static consensus the prediction contradicts, plausibility). A mixin of ``OnlineTracker``.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial.transform import Rotation

from gtr.geometry import geodesic_deg, invert_pose, project, transform_points
from gtr.results import FLAG_DENSE
from gtr.tracking.features import motion_information, structure_tensors
from gtr.tracking.object_model import lift, view_cosines
from gtr.tracking.occlusion import dilate_mask
from gtr.tracking.matching import track_points
from gtr.tracking.registration import register
from gtr.tracking.shadows import lighting_changes
from gtr.tracking.state import Keyframe, TrackedFrame


class CorrespondenceTracking:
    """The per-frame correspondence and registration stage of ``OnlineTracker``."""

    def _use_dense(self, frame: TrackedFrame) -> bool:
        return self.config.mode == "dense" or (self.config.mode == "auto" and frame.low_texture)

    def _track_against(self, kf: Keyframe, frame: TrackedFrame, predicted: np.ndarray, dense: bool
                       ) -> tuple[np.ndarray | None, float]:
        """Pose of ``frame`` from correspondences to keyframe ``kf`` (None if unreliable), and visibility."""
        cfg = self.config
        mark = time.perf_counter()
        if dense:
            frame.flags |= FLAG_DENSE
            ref_px, cur_px = self.dense.match(kf.dense_image, frame.dense_image, kf.mask)
            src, ok_src = lift(ref_px, kf.depth_m, self.K)
            if cfg.dense_min_motion_information > 0 and len(ref_px) and not self._spin_blind:
                # the aperture problem, as for tracks; a spin the geometry cannot see needs every match
                predicted_px = project(transform_points(predicted @ invert_pose(kf.ob_in_cam), src), self.K)
                ok_src &= motion_information(structure_tensors(kf.track_image, ref_px), predicted_px - ref_px) \
                    >= cfg.dense_min_motion_information
            grid = max(int(np.count_nonzero(kf.mask)) // (cfg.dense_step_px ** 2), 1)
            visibility = min(len(ref_px) / grid, 1.0)
            self._reset_chain(kf)
        else:
            ref_px = kf.query_px
            src = kf.query_xyz
            predicted_px = project(transform_points(predicted @ invert_pose(kf.ob_in_cam), src), self.K)
            alive = self.chain_alive.copy()
            cur_px = self.chain_px.copy()
            if alive.any():
                moved, ok = track_points(self.chain_image, frame.track_image, self.chain_px[alive],
                                         predicted_px[alive], window=cfg.lk_window_px,
                                         fb_threshold_px=cfg.fb_threshold_px)
                cur_px[alive] = moved
                alive[np.flatnonzero(alive)[~ok]] = False
            self.chain_image, self.chain_px, self.chain_alive = frame.track_image, cur_px, alive
            visibility = float(alive.mean()) if len(alive) else 0.0
            # Tracks that cannot see their predicted motion (stripes, rims moving along themselves) get no vote.
            ok_src = alive & (motion_information(kf.query_tensors, predicted_px - ref_px)
                              >= cfg.min_motion_information)
        dst, ok_dst = lift(cur_px, frame.depth_m, self.K)
        h, w = frame.mask.shape
        cu = np.clip(np.round(cur_px[:, 0]).astype(int), 0, w - 1)
        cv_ = np.clip(np.round(cur_px[:, 1]).astype(int), 0, h - 1)
        on_object = frame.mask[cv_, cu]
        occluded = frame.occluder is not None and bool(frame.occluder.any())
        if occluded:  # a window over the occluder follows it; a track it covered follows it when it leaves
            on_object &= ~dilate_mask(frame.occluder, cfg.occluder_track_clearance_px)[cv_, cu]
            if not dense:
                self.chain_alive &= on_object
        good = ok_src & ok_dst & on_object
        if dense and cfg.shadow_ratio > 0 and kf.rgb is not None and not self._spin_blind:
            # a shadow's edge drags the dense flow; a spin the geometry cannot see needs every match
            relit = lighting_changes(frame.rgb, frame.depth_m, frame.mask, kf.rgb, kf.mask, self.K,
                                     predicted @ invert_pose(kf.ob_in_cam), cfg.shadow_ratio,
                                     cfg.shadow_chroma_tol, cfg.shadow_dilate_px)
            good &= ~relit[cv_, cu]
        if cfg.min_view_cosine > 0:
            good[good] &= (view_cosines(ref_px[good], kf.depth_m, self.K) >= cfg.min_view_cosine) & \
                (view_cosines(cur_px[good], frame.depth_m, self.K) >= cfg.min_view_cosine)
        frame.timings["match"] = (time.perf_counter() - mark) * 1000
        mark = time.perf_counter()
        src, dst = src[good], dst[good]
        frame.matches = (ref_px[good], src[:, 2].copy(), cur_px[good])
        solved = self._solve(src, dst, ref_px[good], cur_px[good], predicted @ invert_pose(kf.ob_in_cam))
        frame.timings["solve"] = (time.perf_counter() - mark) * 1000
        if solved is None:
            return None, visibility
        if occluded and len(solved[1]) < cfg.surprise_min_inliers and geodesic_deg(
                solved[0][:3, :3], (predicted @ invert_pose(kf.ob_in_cam))[:3, :3]) > cfg.surprise_deg:
            return None, visibility  # behind an occluder, far from the prediction on thin support: no answer
        pose = solved[0] @ kf.ob_in_cam
        if not self._plausible(pose):
            return None, visibility
        return pose, visibility

    def _solve(self, src: np.ndarray, dst: np.ndarray, ref_px: np.ndarray, cur_px: np.ndarray,
               predicted_motion: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | None:
        """Relative motion keyframe -> frame from 3D-3D matches, preferring a consistent moving cluster.

        A consensus of static tracks is no evidence when the motion prediction says they should have
        moved (rotation-invariant texture on a turning object): then the frame has no reliable answer.
        Returns (4x4 motion, indices of its inliers, their RMSE in metres), or None.
        """
        cfg = self.config
        moving = np.linalg.norm(cur_px - ref_px, axis=1) >= cfg.static_track_px
        if moving.sum() >= cfg.min_inliers and (~moving).sum() >= cfg.min_inliers:
            subset = np.flatnonzero(moving)
            result = register(src[subset], dst[subset], noise_bound=cfg.noise_bound_m, min_inliers=cfg.min_inliers)
            motion = result.transformation
            if result.success and (geodesic_deg(motion[:3, :3], np.eye(3)) >= cfg.min_motion_deg
                                   or np.linalg.norm(motion[:3, 3]) >= cfg.min_motion_m) \
                    and not self._static_contradiction(motion, predicted_motion):
                return motion, subset[result.inliers], result.inlier_rmse
        result = register(src, dst, noise_bound=cfg.noise_bound_m, min_inliers=cfg.min_inliers)
        if not result.success:
            return None
        if self._static_contradiction(result.transformation, predicted_motion):
            return None
        return result.transformation, result.inliers, result.inlier_rmse

    def _static_contradiction(self, motion: np.ndarray, predicted_motion: np.ndarray) -> bool:
        """The answer turns the object much less than the motion prediction does about the predicted
        axis (relative to the same keyframe) — or backwards: the signature of rotation-invariant
        texture voting for "no rotation"."""
        predicted = Rotation.from_matrix(predicted_motion[:3, :3]).as_rotvec()
        expected = float(np.linalg.norm(predicted))
        if np.degrees(expected) < self.config.min_contradiction_deg:
            return False
        along = float(Rotation.from_matrix(motion[:3, :3]).as_rotvec() @ predicted) / expected
        return along < 0.5 * expected

    def _reset_chain(self, kf: Keyframe) -> None:
        self.chain_image = kf.track_image
        self.chain_px = kf.query_px.copy()
        self.chain_alive = np.ones(len(kf.query_px), bool)

    def _plausible(self, pose: np.ndarray) -> bool:
        previous = self.history[-1]
        rotation = geodesic_deg(pose[:3, :3], previous[:3, :3])
        shift = np.linalg.norm(pose[:3, 3] - previous[:3, 3])
        return bool(rotation <= self.config.max_jump_deg and shift <= self.config.max_jump_m)
