"""Baselines: open3d's frame-to-frame RGB-D odometry and point-to-plane ICP on masked depth, chained."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from gtr.geometry import canonical_first_pose
from gtr.tracking.object_model import frame_cloud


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


class IcpBaseline:
    """Chains open3d point-to-plane ICP between consecutive masked depth clouds (frame t-1 -> t).

    Each step starts from the previous step's motion (constant velocity) and runs coarse to fine
    (gates 4 and 1.5 voxels); a step with fitness below ``min_fitness`` repeats the last motion.
    """

    def __init__(self, K: np.ndarray, voxel_m: float = 0.003, min_fitness: float = 0.3):
        self.K = K
        self.voxel_m = voxel_m
        self.min_fitness = min_fitness
        self.previous: o3d.geometry.PointCloud | None = None
        self.pose: np.ndarray | None = None
        self.motion = np.eye(4)

    def step(self, rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray) -> np.ndarray:
        cloud = frame_cloud(depth_m, self.K, mask, self.voxel_m, erode_px=0)
        if self.previous is None:
            self.pose = canonical_first_pose(depth_m, self.K, mask)
        elif len(cloud.points) >= 10 and len(self.previous.points) >= 10:
            motion = self.motion
            for gate in (4 * self.voxel_m, 1.5 * self.voxel_m):
                result = o3d.pipelines.registration.registration_icp(
                    self.previous, cloud, gate, motion,
                    o3d.pipelines.registration.TransformationEstimationPointToPlane(),
                    o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=30))
                motion = np.asarray(result.transformation)
            if result.fitness >= self.min_fitness:
                self.motion = motion
            self.pose = self.motion @ self.pose
        else:
            self.pose = self.motion @ self.pose
        if len(cloud.points) >= 10:
            self.previous = cloud
        return self.pose.copy()
