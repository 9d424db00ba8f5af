"""Checks of a frame's pose against evidence the tracking did not use: the geometry (a lost or
re-localised pose against plain ICP from the prediction), the given mask's outline, and the
per-frame confidence. A mixin of ``OnlineTracker``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from gtr.geometry import is_rigid
from gtr.lie import angle_about
from gtr.results import FLAG_GEOMETRY_OVERRULED, FLAG_LOST, FLAG_RELOCALISED, FLAG_SILHOUETTE_OVERRULED
from gtr.tracking.direct import GeometricTarget, blind_rotation_axis
from gtr.tracking.object_model import associate, frame_cloud, geometric_fit, icp_to_model
from gtr.tracking.silhouette import allowed_region, outside_share
from gtr.tracking.state import TrackedFrame


class PoseVerification:
    """The pose checks of ``OnlineTracker``."""

    def _verify_geometry(self, frame: TrackedFrame, pose: np.ndarray, predicted: np.ndarray) -> np.ndarray:
        """A lost or re-localised frame's pose checked against plain point-to-plane ICP from the motion
        prediction: the ICP pose replaces it when it fits the model clearly better (more points within the
        finest gate, or the same share much closer) than ICP started from the tracker's pose does — the
        tracker's pose sits in a basin the geometry contradicts (a re-localisation jump). Where the geometry
        cannot tell the two apart (a can's spin) the tracker's pose stays; RMSE differences below half the
        point-to-plane noise (``geometric_sigma_m``) do not count."""
        cfg = self.config
        found = self._icp_from_prediction(frame, predicted)
        if found is None:
            return pose
        points, icp_pose = found
        # The candidate's own basin: ICP from it keeps what the geometry cannot see (a can's spin) at the
        # candidate's value, so only a basin the geometry contradicts loses.
        own_basin = icp_to_model(frame.cloud, self.model, pose, cfg.icp_distances_m)
        gate = cfg.icp_distances_m[-1]
        fit, rmse = geometric_fit(points, self.model, own_basin, gate)
        icp_fit, icp_rmse = geometric_fit(points, self.model, icp_pose, gate)
        closer = icp_rmse < cfg.verify_rmse_ratio * rmse and rmse - icp_rmse > 0.5 * cfg.geometric_sigma_m
        if icp_fit > fit + cfg.verify_fitness_margin or (icp_fit >= fit - 0.01 and closer):
            frame.flags |= FLAG_GEOMETRY_OVERRULED
            return self._keep_blind_spin(points, icp_pose, pose)
        return pose

    def _icp_from_prediction(self, frame: TrackedFrame, predicted: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(the frame's points, plain point-to-plane ICP of the model from the motion prediction), or None
        when there is too little to align or the ICP pose is not rigid or not plausible. Computed once per
        frame: the geometry and the silhouette checks of one frame share it (same model, same prediction)."""
        if frame.prediction_icp is None:
            frame.prediction_icp = (self._plain_icp_from(frame, predicted),)
        return frame.prediction_icp[0]

    def _plain_icp_from(self, frame: TrackedFrame, predicted: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        points = self._cloud_points(frame)
        if points is None:
            return None
        pose = icp_to_model(frame.cloud, self.model, predicted, self.config.icp_distances_m)
        if not is_rigid(pose, atol=1e-5) or not self._plausible(pose):
            return None
        return points, pose

    def _verify_silhouette(self, frame: TrackedFrame, pose: np.ndarray, predicted: np.ndarray) -> np.ndarray:
        """The pose checked against the frame's mask (given, or propagated with ``silhouette_propagated``:
        its object pixels are cut by depth and the support plane, so they stay where the object is when the
        pose slides; development boxes behind a hand, first mask only, slid 7–13 mm without it): where the
        geometry and the texture are both blind to a motion (a face-on box sliding along its stripes), the
        model's outline is not. When the model at ``pose`` leaves the mask (and the occluder in front of it)
        by ``silhouette_margin`` more of its points than ICP started from the motion prediction does, and that
        ICP fits the geometry as well, it replaces the pose (its spin about an axis the geometry cannot see
        stays the tracker's)."""
        cfg = self.config
        if len(self.model) < 50:
            return pose
        allowed = allowed_region(frame.mask, frame.occluder, cfg.silhouette_tolerance_px)
        share = outside_share(self.model.points, pose, self.K, allowed)
        if share <= cfg.silhouette_margin:
            return pose
        found = self._icp_from_prediction(frame, predicted)
        if found is None:
            return pose
        points, candidate = found
        if outside_share(self.model.points, candidate, self.K, allowed) > share - cfg.silhouette_margin:
            return pose
        gate = cfg.icp_distances_m[-1]
        if geometric_fit(points, self.model, candidate, gate)[0] < \
                geometric_fit(points, self.model, pose, gate)[0] - cfg.verify_fitness_margin:
            return pose  # the geometry contradicts the prediction's basin
        frame.flags |= FLAG_SILHOUETTE_OVERRULED
        return self._keep_blind_spin(points, candidate, pose)

    def _keep_blind_spin(self, points: np.ndarray, geometric_pose: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """``geometric_pose`` turned about the rotation its geometry cannot see (a can's axis) to ``pose``'s
        angle about it: the geometry decides what it sees, the tracker's answer the rest."""
        frame_idx, model_idx, _ = associate(points, self.model, geometric_pose, self.config.icp_distances_m[-1])
        if len(frame_idx) < 10:
            return geometric_pose
        target = GeometricTarget(points[frame_idx], self.model.points[model_idx], self.model.normals[model_idx])
        axis = blind_rotation_axis(geometric_pose, target, self.config.lost_observable_ratio)
        if axis is None:
            return geometric_pose
        direction, point = axis
        angle = angle_about(pose[:3, :3] @ geometric_pose[:3, :3].T, direction)
        turn = Rotation.from_rotvec(angle * direction).as_matrix()
        spin = np.eye(4)
        spin[:3, :3], spin[:3, 3] = turn, point - turn @ point
        return spin @ geometric_pose

    def _confidence(self, frame: TrackedFrame, pose: np.ndarray) -> float:
        """Share of the frame's masked points within the finest ICP gate of the fused model at ``pose``,
        times 0.6 for a re-localised and 0.3 for a lost (predicted) frame (``FrameResult.confidence``)."""
        if frame.cloud is None:
            frame.cloud = frame_cloud(frame.depth_m, self.K, frame.mask, self.config.voxel_m)
        _, _, fitness = associate(np.asarray(frame.cloud.points), self.model, pose, self.config.icp_distances_m[-1])
        weight = 0.3 if frame.flags & FLAG_LOST else 0.6 if frame.flags & FLAG_RELOCALISED else 1.0
        return float(fitness * weight)
