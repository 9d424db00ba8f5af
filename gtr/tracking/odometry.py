"""Baseline: open3d's frame-to-frame RGB-D odometry on masked depth, chained (the benchmark's reference row)."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from gtr.geometry import canonical_first_pose


class OdometryBaseline:
    """Chains ``o3d.pipelines.odometry.compute_rgbd_odometry`` between consecutive masked frames.

    The camera is static and the object moves; the odometry's transform maps points of frame t-1 into
    frame t, so ob_in_cam_t = T · ob_in_cam_t-1. A failed step repeats the last motion.
    """

    def __init__(self, K: np.ndarray, width: int, height: int):
        self.intrinsic = o3d.camera.PinholeCameraIntrinsic(width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        self.option = o3d.pipelines.odometry.OdometryOption()
        self.previous: o3d.geometry.RGBDImage | None = None
        self.pose: np.ndarray | None = None
        self.motion = np.eye(4)
        self.K = K

    def step(self, rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray) -> np.ndarray:
        masked = np.where(mask, depth_m, 0.0).astype(np.float32)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(rgb)), o3d.geometry.Image(masked), depth_scale=1.0,
            depth_trunc=10.0, convert_rgb_to_intensity=True)
        if self.previous is None:
            self.pose = canonical_first_pose(depth_m, self.K, mask)
        else:
            ok, motion, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
                self.previous, rgbd, self.intrinsic, np.eye(4),
                o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm(), self.option)
            if ok:
                self.motion = np.asarray(motion)
            self.pose = self.motion @ self.pose
        self.previous = rgbd
        return self.pose.copy()
