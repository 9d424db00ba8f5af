"""The online tracker: per frame, hybrid appearance/geometry tracking against the last keyframe.

Per frame (README "How the tracker works"): appearance complexity (SIFT density in the mask) → correspondences to the
last keyframe from the query-point tracker (rich texture) or the dense matcher (low texture) → 3D–3D
correspondences from depth → TEASER++-style robust relative pose → keyframe test (rotation from the
last keyframe, visibility, low texture) → keyframes refined by point-to-plane ICP on the fused
keyframe model. Tracking failures re-localise on the keyframe pool; if that fails too the pose is the
motion prediction refined by ICP, flagged LOST. Poses are always finite and rigid.

Query points are tracked frame to frame (small appearance change per step) from their keyframe
positions; the pose is always solved against the keyframe (no pose chaining between keyframes).
Static-looking tracks are the trap of axis-symmetric objects (rotation-invariant stripes, rims and
caps do not move in the image while the object turns): a cluster of moving tracks that agrees on one
rigid motion cannot come from invariant texture, while a static cluster can, so when both exist the
moving cluster wins ("prefer motion").

The tracker's state after a keyframe is a pure function of the keyframes and the last few poses, so
``restore`` plus a replay of the frames since the last keyframe rebuilds it exactly.

The stages live in their own modules, mixed into ``OnlineTracker``: ``correspondences`` (matching and
registration), ``relocalisation``, ``keyframe_selection``, ``refinement``, ``verification`` and
``gtr.pgo.online`` (loop closure); ``config`` holds the settings and ``state`` the keyframes.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial.transform import Rotation

from gtr.geometry import canonical_first_pose, geodesic_deg, invert_pose, is_rigid
from gtr.results import (FLAG_COAST_STOPPED, FLAG_ICP_REJECTED, FLAG_LOST, FLAG_LOW_TEXTURE, FLAG_MASK_PROPAGATED,
                         FLAG_OCCLUDED, FLAG_RELOCALISED, FLAG_SPIN_BLIND, FLAG_SPIN_SCANNED, FrameResult)
from gtr.tracking.features import (SiftDetector, appearance_complexity, corner_points, high_pass, informative_points,
                                   local_normalise, structure_tensors, to_gray)
from gtr.tracking.direct import photometric_image, sample_target
from gtr.tracking.object_model import ObjectModel, lift
from gtr.tracking.occlusion import find_support_plane, propagate_masks
from gtr.tracking.matching import DenseMatcher
from gtr.splat.keyframes import KeyframeSplats
from gtr.pgo.loop import LoopDetector
from gtr.tracking.config import TrackerConfig
from gtr.tracking.state import Keyframe, TrackedFrame, mean_motion, observable_deg, unique_points
from gtr.tracking.correspondences import CorrespondenceTracking
from gtr.tracking.relocalisation import Relocalisation
from gtr.tracking.refinement import KeyframeRefinement
from gtr.tracking.verification import PoseVerification
from gtr.pgo.online import OnlineLoopClosure
from gtr.tracking.keyframe_selection import select_keyframe

__all__ = ["Keyframe", "OnlineTracker", "TrackerConfig"]


class OnlineTracker(CorrespondenceTracking, Relocalisation, KeyframeRefinement, PoseVerification,
                    OnlineLoopClosure):
    """Tracks one object through a sequence; call ``step`` once per frame, in order. The stages live in
    their own modules (correspondences, relocalisation, refinement, verification, ``gtr.pgo.online``);
    this class holds the state and the per-frame sequence."""

    def __init__(self, K: np.ndarray, config: TrackerConfig | None = None):
        self.K = np.asarray(K, np.float64)
        self.config = config or TrackerConfig()
        self.sift = SiftDetector()
        self.dense = DenseMatcher(step_px=self.config.dense_step_px, fb_threshold_px=self.config.fb_threshold_px)
        self.keyframes: list[Keyframe] = []
        self.model = ObjectModel(self.config.voxel_m)
        self.splats = KeyframeSplats(self.K, self.config.splat)
        self.history: list[np.ndarray] = []
        self._coasting: tuple[np.ndarray, np.ndarray] | None = None  # velocity kept while lost
        self._coast_broken = False  # the observable motion changed during this lost streak
        self._absent_streak = False                 # the last frames had the object out of view
        self._spin_blind = True  # the last refinement's geometry missed a rotation (until one says otherwise)
        self._last_seen: tuple[np.ndarray, np.ndarray] | None = None  # (depth m, mask) of the last present frame
        self.frames_seen = 0
        # Frame-to-frame chain of the last keyframe's query points.
        self.chain_image: np.ndarray | None = None
        self.chain_px = np.zeros((0, 2), np.float32)
        self.chain_alive = np.zeros(0, bool)
        self.support_plane: np.ndarray | None = None  # the table the object stands on (from frame 0)
        self.loop = LoopDetector(self.config.pgo, self.config.keyframe_rotation_deg)
        self.corrections: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # last PGO: frame -> (old, new) pose
        self._pending_loop: tuple | None = None  # (distance°, keyframe node, frame, tracked px, ok) awaiting closure

    def step(self, rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray | None, index: int | None = None,
             occluder: np.ndarray | None = None) -> FrameResult:
        """Track one frame: rgb [H, W, 3] uint8, depth [H, W] metres, mask [H, W] bool or None (then it
        is propagated from the model), occluder [H, W] bool or None (a given mask of what is in front of
        the object; added to the occluder found from depth)."""
        start = time.perf_counter()
        index = self.frames_seen if index is None else index
        self.frames_seen = index + 1
        if not self.keyframes:
            return self._first_frame(index, rgb, depth_m, mask, occluder, start)
        predicted = self.predict()
        flags = 0
        given = mask is not None and bool(mask.any()) and not self.config.first_mask_only
        occlusion = propagate_masks(depth_m, self.K, self.model.points, predicted, self.config.voxel_m,
                                    self.config.propagation, self.support_plane, occluder)
        if given:  # the object's own pixels are never occluder (a poor prediction puts them in front)
            occlusion.occluder &= ~mask
        else:
            mask = occlusion.object
            flags |= FLAG_MASK_PROPAGATED
        if self._out_of_view(depth_m, mask, given, occlusion.hidden_px):
            return self._absent(mask, flags, start, occlusion.occluder)
        returning = self._absent_streak
        if returning:
            predicted = self._reacquisition_start(depth_m, mask)
        # Appearance complexity (SIFT density in the mask) decides points or dense matching.
        frame = self._prepare(rgb, depth_m, mask, flags)
        frame.occluder = occlusion.occluder
        last = self.keyframes[-1]
        if returning:  # its rotation is unknown: the keyframes, not the held pose, say where it is
            found = self._reacquire(frame, predicted)
            if found is not None:
                predicted = found
                frame.flags |= FLAG_RELOCALISED
            self.history = [predicted]  # the motion check and the prediction judge from this start
        pose, visibility = self._coarse_pose(frame, last, predicted)
        if occlusion.hidden_share > self.config.occluded_share:
            frame.flags |= FLAG_OCCLUDED
        is_keyframe = select_keyframe(frame, pose, last.ob_in_cam, visibility, occlusion.hidden_share, self.config)
        if is_keyframe or self.config.refine_all_frames:
            mark = time.perf_counter()
            pose = self._refine(frame, pose)
            frame.timings["refine"] = (time.perf_counter() - mark) * 1000
            if frame.spin_blind is not None:
                self._spin_blind = frame.spin_blind
        mark = time.perf_counter()
        pose = self._verified(frame, pose, predicted)
        frame.timings["checks"] = (time.perf_counter() - mark) * 1000
        complexity = float("nan")
        if is_keyframe:  # geometric complexity decides 3DGS render-and-compare
            complexity = self._frame_complexity(frame)
            if self.config.splat.applies(complexity) and len(self.splats):
                mark = time.perf_counter()
                pose = self._refine_splat(frame, pose)
                frame.timings["gs_refine"] = (time.perf_counter() - mark) * 1000
        if not is_rigid(pose, atol=1e-5):  # never write (or keyframe) a non-rigid pose
            pose = self.history[-1].copy()
            frame.flags |= FLAG_LOST
        self.corrections = {}
        frame.confidence = self._confidence(frame, pose)
        if is_keyframe:
            self._add_keyframe(index, frame, pose, complexity)
            if self.config.pgo.enabled:
                mark = time.perf_counter()
                if self._close_loop(frame):
                    pose = self.keyframes[-1].ob_in_cam.copy()
                frame.timings["loop"] = (time.perf_counter() - mark) * 1000
        self._update_motion(frame, pose, predicted, returning)
        return self._result(frame, pose, is_keyframe, complexity, start)

    def _first_frame(self, index: int, rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray | None,
                     occluder: np.ndarray | None, start: float) -> FrameResult:
        """Frame 0 defines the object frame (``canonical_first_pose``), the support plane and keyframe 0."""
        if mask is None or not mask.any():
            raise ValueError("the first frame needs a non-empty mask")
        frame = self._prepare(rgb, depth_m, mask, 0)
        frame.occluder = occluder
        pose = canonical_first_pose(depth_m, self.K, mask)
        self.support_plane = find_support_plane(depth_m, self.K, mask, self.config.propagation)
        kf = self._add_keyframe(index, frame, pose)
        frame.confidence = 1.0  # the object frame is defined by this frame
        self.history.append(pose)
        return self._result(frame, pose, True, kf.geometric_complexity, start)

    def _coarse_pose(self, frame: TrackedFrame, last: Keyframe, predicted: np.ndarray) -> tuple[np.ndarray, float]:
        """The frame's pose from correspondences to the last keyframe (query points or dense matches, then
        the robust registration), else re-localised on the keyframe pool, else the motion prediction
        (flag lost); and the query points' visibility."""
        dense = self._use_dense(frame)
        if dense and self.config.mode == "auto" and self.chain_alive.sum() >= 3 * self.config.min_inliers:
            dense = False  # low texture by the count, but enough live query tracks: they are more precise
        pose, visibility = self._track_against(last, frame, predicted, dense)
        if pose is None and dense and self.config.mode == "auto":  # texture may still be enough for points
            pose, other_visibility = self._track_against(last, frame, predicted, False)
            visibility = max(visibility, other_visibility)
        if pose is None:
            mark = time.perf_counter()
            pose = self._relocalise(frame, predicted)
            frame.timings["relocalise"] = (time.perf_counter() - mark) * 1000
            frame.flags |= FLAG_RELOCALISED if pose is not None else FLAG_LOST
        if pose is None:
            pose = predicted
        return pose, visibility

    def _verified(self, frame: TrackedFrame, pose: np.ndarray, predicted: np.ndarray) -> np.ndarray:
        """The pose after the checks against the geometry (lost / re-localised frames) and the mask."""
        if self.config.verify_geometry and self._doubtful(frame, pose, predicted):
            pose = self._verify_geometry(frame, pose, predicted)
        if self.config.silhouette_margin > 0 and (self.config.silhouette_propagated
                                                  or not frame.flags & FLAG_MASK_PROPAGATED):
            pose = self._verify_silhouette(frame, pose, predicted)
        return pose

    def _doubtful(self, frame: TrackedFrame, pose: np.ndarray, predicted: np.ndarray) -> bool:
        """Whether the geometry check applies: a lost or re-localised frame, a pose whose refinement was
        rejected (``verify_rejected``), or one that jumped ``verify_jump_deg`` from the motion prediction."""
        cfg = self.config
        if frame.flags & (FLAG_LOST | FLAG_RELOCALISED):
            return True
        if cfg.verify_rejected and frame.flags & FLAG_ICP_REJECTED:
            return True
        return cfg.verify_jump_deg > 0 and geodesic_deg(pose[:3, :3], predicted[:3, :3]) > cfg.verify_jump_deg

    def _update_motion(self, frame: TrackedFrame, pose: np.ndarray, predicted: np.ndarray, returning: bool) -> None:
        """The pose history and the coasting state after a frame: a lost frame coasts on the velocity of
        the tracked frames before its streak (its blind rotation stops when the visible motion changed)."""
        lost = bool(frame.flags & FLAG_LOST)
        # a sliver left beside an occluder says little about how the object moved
        judged = self.config.coast_break_occluded or not frame.flags & FLAG_OCCLUDED
        if lost and judged and self._coasting is not None and \
                0 < self.config.coast_break_deg < observable_deg(pose @ invert_pose(predicted), frame.blind_axis):
            self._coast_broken = True
        if returning:  # the motion before the absence says nothing about the motion after it
            self.history, self._absent_streak = [], False
        self._last_seen = (frame.depth_m, frame.mask)
        self.history.append(pose)
        if lost and self.config.lost_anchor == "unobservable" and len(self.history) >= 3:
            if self._coast_broken:  # no rotation known: the geometry corrects what it sees, the rest holds
                self._coasting = (np.zeros(3), self._velocity(self.config.velocity_window)[1])
                frame.flags |= FLAG_COAST_STOPPED
            elif self._coasting is None:  # the longer window of tracked frames sets the coasting velocity
                self._coasting = mean_motion(self.history[:-1][-self.config.coast_window:])
            elif self.config.coast_rate_from_scans and frame.flags & FLAG_SPIN_SCANNED:
                # the scan measured the blind rotation: the window up to this frame is a longer baseline
                self._coasting = mean_motion(self.history[-self.config.coast_window:])
        else:
            self._coasting, self._coast_broken = None, False
        self.history = self.history[-self.history_length:]

    def predict(self) -> np.ndarray:
        """Constant-velocity prediction of the next pose: the mean per-frame motion over the last
        ``velocity_window`` poses (one noisy pose would otherwise set the velocity). While frames are lost
        with ``lost_anchor = unobservable``, the velocity of the last tracked window is kept: a lost
        frame's pose is the prediction plus geometric corrections, and feeding those back would let
        the directions the geometry cannot see (a can's spin) drift."""
        if len(self.history) < 2:
            return self.history[-1].copy()
        rotvec, displacement = self._coasting if self._coasting is not None else \
            self._velocity(self.config.velocity_window)
        step = np.eye(4)
        step[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
        # The object centre's per-frame displacement, applied about the current centre.
        centre_now = self.history[-1][:3, 3]
        step[:3, 3] = centre_now + displacement - step[:3, :3] @ centre_now
        return step @ self.history[-1]

    def _velocity(self, window: int) -> tuple[np.ndarray, np.ndarray]:
        """(camera-frame rotation vector, object-centre displacement) per frame over the last ``window`` poses."""
        return mean_motion(self.history[-window:])

    @property
    def history_length(self) -> int:
        """How many recent poses the prediction uses (``restore`` needs at least these)."""
        return max(self.config.velocity_window,
                   self.config.coast_window if self.config.lost_anchor == "unobservable" else 0)

    def restore(self, keyframes: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
                recent_poses: list[np.ndarray], lost_streak: int = 0, coast_stopped: bool = False,
                spin_blind: bool = True, scanned_in_streak: int | None = None) -> None:
        """Rebuild the state right after the last stored keyframe.

        ``keyframes``: ``(index, rgb, depth_m, mask, ob_in_cam)`` of every keyframe, in order;
        ``recent_poses``: the poses of the frames up to and including the last keyframe (the last
        ``history_length`` are kept); ``lost_streak``: how many of the last of them were lost frames (their
        coasting velocity is re-derived from the poses before them, so pass those too); ``coast_stopped``:
        the last of them was flagged ``coast_stopped``; ``spin_blind``: it was flagged ``spin_blind``;
        ``scanned_in_streak``: how many frames before the last the latest lost frame after the streak's first
        flagged ``spin_scanned`` lies (0 = the last; with ``coast_rate_from_scans`` it re-set the rate).
        Then ``step`` the frames after the last keyframe again to reach the exact state of the run.
        """
        # The loop search starts afresh (its state is not stored): see the README's known limits.
        self._reset_keyframe_state()
        for index, rgb, depth_m, mask, pose in keyframes:
            self._add_keyframe(index, self._prepare(rgb, depth_m, mask, 0), np.asarray(pose, np.float64))
        if keyframes:  # the first keyframe is frame 0 with its given mask, as in ``step``
            self.support_plane = find_support_plane(keyframes[0][2], self.K, keyframes[0][3],
                                                    self.config.propagation)
        recent = [np.asarray(p, np.float64) for p in recent_poses]
        self.history = recent[-self.history_length:]
        before = recent[:len(recent) - lost_streak]
        if lost_streak and self.config.lost_anchor == "unobservable" and len(before) >= 2:
            if self.config.coast_rate_from_scans and scanned_in_streak is not None:  # that frame re-set the rate
                before = recent[:len(recent) - scanned_in_streak]
            self._coasting = mean_motion(before[-self.config.coast_window:])
            if coast_stopped:
                self._coasting, self._coast_broken = (np.zeros(3), self._velocity(self.config.velocity_window)[1]), True
        self.frames_seen = keyframes[-1][0] + 1 if keyframes else 0
        self._absent_streak = False
        self._spin_blind = spin_blind
        if self.keyframes:
            self._last_seen = (self.keyframes[-1].depth_m, self.keyframes[-1].mask)

    def _reset_keyframe_state(self) -> None:
        """Empty keyframe pool, fused model, 3DGS pool, pose history and loop search."""
        self.keyframes, self.model, self.history = [], ObjectModel(self.config.voxel_m), []
        self._coasting = None
        self.splats = KeyframeSplats(self.K, self.config.splat)
        self.loop = LoopDetector(self.config.pgo, self.config.keyframe_rotation_deg)
        self._pending_loop = None

    def _prepare(self, rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, flags: int) -> TrackedFrame:
        mark = time.perf_counter()
        gray = to_gray(rgb)
        keypoints = self.sift.detect(gray, mask)
        complexity = appearance_complexity(keypoints.points, mask)
        low = complexity < self.config.low_texture_threshold
        if low:
            flags |= FLAG_LOW_TEXTURE
        frame = TrackedFrame(rgb, depth_m, mask, gray, local_normalise(gray, self.config.normalise_sigma_px),
                       high_pass(gray, self.config.high_pass_sigma_px),
                       photometric_image(gray, self.config.normalise_sigma_px), keypoints, complexity, low, flags)
        frame.timings["features"] = (time.perf_counter() - mark) * 1000
        return frame

    def _add_keyframe(self, index: int, frame: TrackedFrame, pose: np.ndarray, complexity: float | None = None,
                      feed_splats: bool = True) -> Keyframe:
        cfg = self.config
        if complexity is None:
            complexity = self._frame_complexity(frame)
        cloud = frame.cloud
        xyz, valid = lift(frame.keypoints.points, frame.depth_m, self.K)
        keypoints = frame.keypoints.subset(valid)
        xyz = xyz[valid]
        candidates = unique_points(np.concatenate([keypoints.points, corner_points(frame.gray, frame.mask,
                                                                                     cfg.max_query_points)]))
        query_xyz, valid = lift(candidates, frame.depth_m, self.K)
        valid &= informative_points(candidates, frame.gray, frame.mask, cfg.min_silhouette_px, cfg.min_eigen_ratio)
        query_px = candidates[valid][: cfg.max_query_points]
        query_xyz = query_xyz[valid][: cfg.max_query_points]
        tensors = structure_tensors(frame.gray, query_px)
        kf = Keyframe(index, pose.copy(), frame.track_image, frame.dense_image, frame.depth_m, frame.mask, keypoints,
                      xyz, query_px, query_xyz, tensors,
                      sample_target(frame.photo_image, frame.depth_m, frame.mask, self.K, pose, cfg.photometric_points),
                      frame.low_texture, complexity, self._edge_to(frame, pose))
        if cfg.shadow_ratio > 0:
            kf.rgb = frame.rgb
        if cfg.spin_print_frames > 0 and cfg.spin_scan_deg > 0:
            kf.gray = frame.gray
            if frame.print_image is not None:
                kf.spin_target = sample_target(frame.print_image, frame.depth_m, frame.mask, self.K, pose,
                                               cfg.photometric_points)
        self.keyframes.append(kf)
        if feed_splats and (cfg.splat.applies(complexity) or (cfg.splat.mode == "auto" and not self.splats)):
            # Keyframes of smooth geometry (and the first one) feed the render-and-compare pool.
            self.splats.add(index, frame.rgb, frame.depth_m, frame.mask, pose)
        self.model.add(cloud, pose)
        self._reset_chain(kf)
        return kf

    def _result(self, frame: TrackedFrame, pose: np.ndarray, keyframe: bool, complexity: float, start: float
                ) -> FrameResult:
        frame.timings["total"] = (time.perf_counter() - start) * 1000
        if self._spin_blind:  # stored, so that a resume restores it
            frame.flags |= FLAG_SPIN_BLIND
        return FrameResult(ob_in_cam=pose, keyframe=keyframe, appearance_complexity=frame.complexity,
                           geometric_complexity=complexity, flags=frame.flags, timings_ms=dict(frame.timings),
                           confidence=frame.confidence,
                           mask=frame.mask, occluder=frame.occluder,
                           corrected_keyframes={i: new for i, (_, new) in self.corrections.items()})
