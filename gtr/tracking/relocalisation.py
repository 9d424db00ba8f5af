"""When tracking fails or the object leaves the view: re-localisation on the keyframe pool (SIFT +
registration), absence (too little of the object in view) and re-acquisition when it comes back
(appearance first, then ICP from turned starts). A mixin of ``OnlineTracker``.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial.transform import Rotation

from gtr.geometry import geodesic_deg, invert_pose, is_rigid
from gtr.results import FLAG_ABSENT, FrameResult
from gtr.tracking.object_model import frame_cloud, geometric_fit, icp_to_model, lift
from gtr.tracking.matching import match_descriptors
from gtr.tracking.registration import register
from gtr.tracking.state import TrackedFrame, object_centroid


class Relocalisation:
    """Re-localisation, absence and re-acquisition for ``OnlineTracker``."""

    def _relocalise(self, frame: TrackedFrame, predicted: np.ndarray) -> np.ndarray | None:
        """Match SIFT descriptors against the keyframes closest in orientation to the prediction."""
        if len(frame.keypoints) < self.config.min_inliers:
            return None
        dst_all, ok_all = lift(frame.keypoints.points, frame.depth_m, self.K)
        order = sorted(self.keyframes[:-1] if len(self.keyframes) > 1 else self.keyframes,
                       key=lambda kf: geodesic_deg(kf.ob_in_cam[:3, :3], predicted[:3, :3]))
        for kf in order[: self.config.relocalise_candidates]:
            pairs = match_descriptors(kf.keypoints.descriptors, frame.keypoints.descriptors)
            if len(pairs) < self.config.min_inliers:
                continue
            pairs = pairs[ok_all[pairs[:, 1]]]
            src = kf.keypoints_xyz[pairs[:, 0]]
            result = register(src, dst_all[pairs[:, 1]], noise_bound=self.config.noise_bound_m,
                              min_inliers=2 * self.config.min_inliers)
            if result.success and not self._static_contradiction(result.transformation,
                                                                 predicted @ invert_pose(kf.ob_in_cam)):
                pose = result.transformation @ kf.ob_in_cam
                # Repeated print (the same word twice on a label) can fake a rigid cluster: the answer must
                # also agree with the motion prediction.
                if self._plausible(pose) and geodesic_deg(pose[:3, :3], predicted[:3, :3]) \
                        <= self.config.relocalise_max_deviation_deg:
                    return pose
        return None

    def _out_of_view(self, depth_m: np.ndarray, mask: np.ndarray, given: bool, hidden_px: int) -> bool:
        """Too little of the object to track: fewer than ``min_object_pixels`` masked depth pixels, or a
        propagated mask under ``min_propagated_share`` of the last keyframe's (the model projected where
        the object was finds only what lies around it) that the ``hidden_px`` pixels of the expected
        silhouette behind an occluder do not explain (then it is hidden, not gone)."""
        pixels = int(np.count_nonzero(mask & (depth_m > 0)))
        if pixels < self.config.min_object_pixels:
            return True
        last = self.keyframes[-1]
        return not given and pixels + hidden_px < \
            self.config.min_propagated_share * np.count_nonzero(last.mask & (last.depth_m > 0))

    def _absent(self, mask: np.ndarray, flags: int, start: float, occluder: np.ndarray) -> FrameResult:
        """The object is out of view: hold the last pose (flag ``absent``), stop any coasting, and
        re-acquire when it returns (:meth:`_reacquisition_start`, :meth:`_reacquire`)."""
        pose = self.history[-1].copy()
        self._absent_streak = True
        self._coasting, self._coast_broken = None, False
        self.history = (self.history + [pose])[-self.history_length:]
        return FrameResult(ob_in_cam=pose, keyframe=False, flags=flags | FLAG_ABSENT, mask=mask, confidence=0.0,
                           timings_ms={"total": (time.perf_counter() - start) * 1000}, occluder=occluder)

    def _reacquisition_start(self, depth_m: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The start of the first frame after an absence: the held pose moved by the shift of the object
        points' centroid since the object was last seen (its rotation is unknown: kept)."""
        pose = self.history[-1].copy()
        now = object_centroid(depth_m, mask, self.K)
        before = object_centroid(*self._last_seen, self.K) if self._last_seen is not None else None
        if now is not None and before is not None:
            pose[:3, 3] += now - before
        return pose

    def _reacquire(self, frame: TrackedFrame, start: np.ndarray) -> np.ndarray | None:
        """The object's pose when it comes back into view: SIFT matches against every keyframe registered,
        the answer with most inliers (at least twice ``min_inliers``); failing that (low texture), plain
        ICP of the model from ``start`` turned by up to ±90° about each camera axis, the best fit
        (:meth:`_reacquire_geometric`). None if neither finds the object."""
        best = self._reacquire_appearance(frame)
        return best if best is not None else self._reacquire_geometric(frame, start)

    def _cloud_points(self, frame: TrackedFrame) -> np.ndarray | None:
        """The frame's masked depth as a cloud (built once, kept on ``frame.cloud``) and its points [P, 3]
        (camera frame); None when it or the fused model has too few points for ICP."""
        if frame.cloud is None:
            frame.cloud = frame_cloud(frame.depth_m, self.K, frame.mask, self.config.voxel_m)
        if len(frame.cloud.points) < 50 or len(self.model) < 50:
            return None
        return np.asarray(frame.cloud.points)

    def _reacquire_geometric(self, frame: TrackedFrame, start: np.ndarray) -> np.ndarray | None:
        cfg = self.config
        points = self._cloud_points(frame)
        if points is None:
            return None
        centre = start[:3, 3]
        best, best_score = None, (cfg.icp_min_fitness, 0.0)
        for axis in np.eye(3):
            for angle in (0.0, 15.0, -15.0, 30.0, -30.0, 45.0, -45.0, 60.0, -60.0, 90.0, -90.0):
                if angle == 0.0 and axis[0] != 1.0:
                    continue  # the unturned start once
                turn = np.eye(4)
                turn[:3, :3] = Rotation.from_rotvec(np.radians(angle) * axis).as_matrix()
                turn[:3, 3] = centre - turn[:3, :3] @ centre
                pose = icp_to_model(frame.cloud, self.model, turn @ start, cfg.icp_distances_m)
                if not is_rigid(pose, atol=1e-5):
                    continue
                fit, rmse = geometric_fit(points, self.model, pose, cfg.icp_distances_m[-1])
                if (fit, -rmse) > best_score:
                    best, best_score = pose, (fit, -rmse)
        return best

    def _reacquire_appearance(self, frame: TrackedFrame) -> np.ndarray | None:
        if len(frame.keypoints) < self.config.min_inliers:
            return None
        dst_all, ok_all = lift(frame.keypoints.points, frame.depth_m, self.K)
        best, best_inliers = None, 0
        for kf in self.keyframes:
            pairs = match_descriptors(kf.keypoints.descriptors, frame.keypoints.descriptors)
            if len(pairs) < self.config.min_inliers:
                continue
            pairs = pairs[ok_all[pairs[:, 1]]]
            result = register(kf.keypoints_xyz[pairs[:, 0]], dst_all[pairs[:, 1]], noise_bound=self.config.noise_bound_m,
                              min_inliers=2 * self.config.min_inliers)
            if result.success and len(result.inliers) > best_inliers:
                best, best_inliers = result.transformation @ kf.ob_in_cam, len(result.inliers)
        return best
