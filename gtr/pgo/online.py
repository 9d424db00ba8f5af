"""Loop closure while tracking: the keyframe chain's edges, the loop search back to the canonical
keyframe, and the pose-graph optimisation (``graph.optimise_pose_graph``) that re-expresses every
keyframe, the fused model and the pose history when a loop closes; also its offline replay
(``pgo=offline``). A mixin of ``gtr.tracking.tracker.OnlineTracker``.
"""

from __future__ import annotations

import numpy as np

from gtr.geometry import invert_pose, project, transform_points
from gtr.tracking.object_model import ObjectModel, frame_cloud
from gtr.tracking.matching import track_points
from gtr.pgo.graph import EdgeMatches, optimise_pose_graph
from gtr.tracking.state import TrackedFrame


class OnlineLoopClosure:
    """Loop closure and pose-graph optimisation for ``OnlineTracker`` (``pgo=on``)."""

    def _edge_to(self, frame: TrackedFrame, pose: np.ndarray) -> EdgeMatches | None:
        """Matches previous keyframe -> this one for the pose graph.

        ``pgo.consecutive_edges = estimated`` (default): the previous keyframe's query points moved by the
        refined relative pose — the refinement is more precise than the raw tracks (LK lags on curved
        surfaces), so the chain keeps its accuracy and PGO only spreads the loop's discrepancy along it.
        ``tracked``: the raw tracked matches (that fallback to estimated where tracking gave none)."""
        if not self.keyframes:
            return None
        prev = self.keyframes[-1]
        i, j = len(self.keyframes) - 1, len(self.keyframes)
        limit = self.config.pgo.max_matches_per_edge
        tracked = self.config.pgo.consecutive_edges == "tracked"
        if tracked and frame.matches is not None and len(frame.matches[0]) >= self.config.min_inliers:
            src, depth, dst = frame.matches
        elif len(prev.query_xyz):
            motion = pose @ invert_pose(prev.ob_in_cam)
            src, depth = prev.query_px, prev.query_xyz[:, 2]
            dst = project(transform_points(motion, prev.query_xyz), self.K)
        else:
            return None
        step = max(1, int(np.ceil(len(src) / limit)))
        return EdgeMatches(i, j, np.asarray(src[::step], np.float64), np.asarray(depth[::step], np.float64),
                           np.asarray(dst[::step], np.float64))

    def _close_loop(self, frame: TrackedFrame) -> bool:
        """Detect a loop back to the canonical keyframe; once found, wait while the turn keeps coming
        closer to the canonical view, then close at the nearest keyframe (a loop edge across a smaller
        view change is more precise). True if a loop closed on this keyframe."""
        cfg = self.config
        canon_index = self.loop.canonical
        if canon_index >= len(self.keyframes) - 1:
            return False
        canon, current = self.keyframes[canon_index], self.keyframes[-1]
        distance = self.loop.distance_deg(canon.ob_in_cam, current.ob_in_cam)
        if self._pending_loop is not None:
            if distance < self._pending_loop[0]:
                self._pending_loop = None  # still approaching: re-measure at this keyframe below
            else:
                return self._finish_pending_loop()
        low = float(np.mean([kf.low_texture for kf in self.keyframes]))
        if not self.loop.should_measure(canon.ob_in_cam, current.ob_in_cam, low) or len(canon.query_px) == 0:
            return False
        motion = current.ob_in_cam @ invert_pose(canon.ob_in_cam)
        predicted = project(transform_points(motion, canon.query_xyz), self.K)
        tracked, ok = track_points(canon.track_image, frame.track_image, canon.query_px, predicted,
                                   window=cfg.lk_window_px, fb_threshold_px=cfg.fb_threshold_px)
        h, w = frame.mask.shape
        inside = (predicted[:, 0] >= 0) & (predicted[:, 0] < w) & (predicted[:, 1] >= 0) & (predicted[:, 1] < h)
        cu = np.clip(np.round(tracked[:, 0]).astype(int), 0, w - 1)
        cv_ = np.clip(np.round(tracked[:, 1]).astype(int), 0, h - 1)
        ok &= inside & frame.mask[cv_, cu]
        if not self.loop.triggers(canon.ob_in_cam, current.ob_in_cam, float(ok.mean())):
            return False
        self._pending_loop = (distance, len(self.keyframes) - 1, frame, tracked, ok)
        if distance <= cfg.keyframe_rotation_deg / 2:
            return self._finish_pending_loop()  # as close as keyframes get
        return False

    def finish(self) -> dict[int, np.ndarray]:
        """Close a loop still waiting at the end of the sequence; returns the corrected keyframe poses
        (frame index -> 4x4), empty if nothing changed. Call once after the last frame."""
        self.corrections = {}
        if self._pending_loop is not None:
            self._finish_pending_loop()
        return {i: new for i, (_, new) in self.corrections.items()}

    def close_loops_offline(self, keyframes: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
                            ) -> dict[int, np.ndarray]:
        """``pgo.offline``: loop closure over a finished run's keyframe pool, without tracking again.

        ``keyframes``: ``(index, rgb, depth_m, mask, ob_in_cam)`` of every stored keyframe, in order. They
        are replayed through the online loop search and pose graph: each enters at its stored pose carried
        by the corrections made so far (it keeps its stored pose relative to the previous keyframe, as
        tracking would have given it). Returns the keyframes whose pose changed (frame index -> 4x4).
        The replay replaces this tracker's state; use a fresh tracker for it.
        """
        self._reset_keyframe_state()
        stored: dict[int, np.ndarray] = {}
        for index, rgb, depth_m, mask, pose in keyframes:
            pose = np.asarray(pose, np.float64)
            if self.keyframes:
                previous = self.keyframes[-1]
                carried = previous.ob_in_cam @ invert_pose(stored[previous.index]) @ pose
            else:
                carried = pose
            stored[index] = pose
            frame = self._prepare(rgb, depth_m, mask, 0)
            self._add_keyframe(index, frame, carried, feed_splats=False)
            self._close_loop(frame)
        if self._pending_loop is not None:
            self._finish_pending_loop()
        self.corrections = {}
        return {kf.index: kf.ob_in_cam.copy() for kf in self.keyframes
                if np.abs(kf.ob_in_cam - stored[kf.index]).max() > 1e-12}

    def _finish_pending_loop(self) -> bool:
        """Optimise the keyframe pose graph with the pending loop edge; re-express every keyframe (and
        the fused model) and record the corrections. True if the loop edge survived verification."""
        cfg = self.config
        _, node, frame, tracked, ok = self._pending_loop
        self._pending_loop = None
        canon_index = self.loop.canonical
        canon, closing_kf = self.keyframes[canon_index], self.keyframes[node]
        edges = [kf.edge for kf in self.keyframes[1:] if kf.edge is not None]
        step = max(1, int(np.ceil(ok.sum() / cfg.pgo.max_matches_per_edge)))
        src_px, src_xyz = canon.query_px[ok][::step], canon.query_xyz[ok][::step]
        if cfg.pgo.closing_edge == "refined":
            # The closing keyframe refined against the canonical keyframe alone (its cloud and image):
            # the loop's relative pose without the chain's drift, as precise as the tracker's refinement.
            canon_model = ObjectModel(cfg.voxel_m)
            canon_model.add(frame_cloud(canon.depth_m, self.K, canon.mask, cfg.voxel_m), canon.ob_in_cam)
            flags = frame.flags
            closed_pose = self._refine_against(frame, closing_kf.ob_in_cam, canon_model, canon)
            frame.flags = flags  # a rejected closing refinement is not a flag of the frame itself
            dst_px = project(transform_points(closed_pose @ invert_pose(canon.ob_in_cam), src_xyz), self.K)
        else:
            dst_px = tracked[ok][::step]
        closing = EdgeMatches(canon_index, node, src_px.astype(np.float64), src_xyz[:, 2].astype(np.float64),
                              np.asarray(dst_px, np.float64))
        poses = np.stack([kf.ob_in_cam for kf in self.keyframes])
        result = optimise_pose_graph(poses, edges + [closing], self.K, kernel=cfg.pgo.kernel,
                                     deltas_px=cfg.pgo.deltas_px, iterations=cfg.pgo.iterations,
                                     drift_deg_per_keyframe=cfg.pgo.drift_deg_per_keyframe,
                                     min_gate_deg=cfg.pgo.min_gate_deg)
        self.loop.closed(len(self.keyframes) - 1)
        if not result.edges_kept[-1]:
            return False  # the closing edge failed verification: nothing to correct
        current = self.keyframes[-1]
        self.corrections = {kf.index: (kf.ob_in_cam.copy(), result.poses[k]) for k, kf in enumerate(self.keyframes)}
        self.model = ObjectModel(cfg.voxel_m)
        for k, kf in enumerate(self.keyframes):
            kf.ob_in_cam = result.poses[k].copy()
            self.model.add(frame_cloud(kf.depth_m, self.K, kf.mask, cfg.voxel_m), kf.ob_in_cam)
        old_current = self.corrections[current.index][0]
        self.history = [current.ob_in_cam @ invert_pose(old_current) @ p for p in self.history]
        self._coasting = None  # camera-frame velocity of the old poses
        return True
