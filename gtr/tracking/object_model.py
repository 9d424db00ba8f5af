"""Depth lookups, the fused object model, geometric complexity, model association."""

from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from gtr.geometry import invert_pose, lift, rotation_about, transform_points


def view_cosines(points_px: np.ndarray, depth_m: np.ndarray, K: np.ndarray, step_px: float = 2.0) -> np.ndarray:
    """[N] |cos| of the angle between the surface normal (from depth differences) and the viewing ray.

    Near 0 on surfaces seen edge-on, where tracks are biased (foreshortened patches) and depth is unstable.
    """
    offsets = np.array([[step_px, 0], [-step_px, 0], [0, step_px], [0, -step_px]], np.float32)
    xyz = [lift(points_px + o, depth_m, K)[0] for o in offsets]
    normal = np.cross(xyz[0] - xyz[1], xyz[2] - xyz[3])
    centre = lift(points_px, depth_m, K)[0]
    cos = np.abs((normal * centre).sum(axis=1)) / (np.linalg.norm(normal, axis=1) * np.linalg.norm(centre, axis=1) + 1e-12)
    return np.nan_to_num(cos)


def frame_cloud(depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray, voxel_m: float, erode_px: int = 2
                ) -> o3d.geometry.PointCloud:
    """Masked depth as a voxel-downsampled camera-frame cloud with normals oriented to the camera."""
    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=erode_px) > 0 if erode_px else mask
    v, u = np.nonzero(inner & (depth_m > 0))
    z = depth_m[v, u].astype(np.float64)
    points = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(voxel_m)
    if len(cloud.points) < 10:
        return o3d.geometry.PointCloud()
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=voxel_m * 4, max_nn=30))
    cloud.orient_normals_towards_camera_location(np.zeros(3))
    return cloud


def denoised_depth(depth_m: np.ndarray, mask: np.ndarray, K: np.ndarray, sigma_m: float, range_m: float = 0.005
                   ) -> np.ndarray:
    """Depth (metres, 0 = invalid) under an edge-preserving bilateral filter ``sigma_m`` wide on the object
    (converted to pixels at the masked median depth) and ``range_m`` in depth: invalid pixels and pixels
    across a depth edge get no weight. ``sigma_m <= 0`` or an empty mask: a copy.

    Per-pixel axial noise (about 1.3 mm at 0.5 m) is a large share of a 1 cm patch's smallest covariance
    eigenvalue: on raw noisy depth every class measures 0.05–0.07 (medians; noise free 0.006–0.017). Under a
    1.6 mm filter noise-free and noisy frames of the same object measure within about 10 % (medians).
    """
    depth = depth_m.astype(np.float32)  # a copy
    on_object = depth[mask & (depth > 0)]
    if sigma_m <= 0 or on_object.size == 0:
        return depth
    sigma_px = float(sigma_m * K[0, 0] / np.median(on_object))
    smoothed = cv2.bilateralFilter(depth, d=2 * int(np.ceil(2 * sigma_px)) + 1, sigmaColor=range_m, sigmaSpace=sigma_px)
    return np.where(depth > 0, smoothed, 0.0).astype(np.float32)


def geometric_complexity(cloud: o3d.geometry.PointCloud, radius_m: float, max_nn: int = 30) -> float:
    """Mean local curvature λ1/(λ1+λ2+λ3) (λ1 smallest covariance eigenvalue) over the cloud's points."""
    if len(cloud.points) < 10:
        return float("nan")
    probe = o3d.geometry.PointCloud(cloud.points)
    probe.estimate_covariances(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=max_nn))
    eigenvalues = np.linalg.eigvalsh(np.asarray(probe.covariances))
    total = eigenvalues.sum(axis=1)
    good = total > 0
    return float(np.mean(eigenvalues[good, 0] / total[good]))


class ObjectModel:
    """Fused keyframe points with normals in the object frame (voxel-merged)."""

    def __init__(self, voxel_m: float):
        self.voxel = voxel_m
        self.cloud = o3d.geometry.PointCloud()
        self._tree: cKDTree | None = None

    def add(self, cloud_cam: o3d.geometry.PointCloud, ob_in_cam: np.ndarray) -> None:
        piece = o3d.geometry.PointCloud(cloud_cam)
        piece.transform(invert_pose(ob_in_cam))
        merged = self.cloud + piece
        self.cloud = merged.voxel_down_sample(self.voxel)
        self._tree = None

    @property
    def tree(self) -> cKDTree:
        """KD-tree over the model points (rebuilt after each ``add``)."""
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return self._tree

    @property
    def normals(self) -> np.ndarray:
        return np.asarray(self.cloud.normals)

    @property
    def points(self) -> np.ndarray:
        return np.asarray(self.cloud.points)

    def __len__(self) -> int:
        return len(self.cloud.points)


def revolution_share(model: ObjectModel, axis_obj: tuple[np.ndarray, np.ndarray], angle_deg: float = 10.0,
                     tol_m: float = 0.003) -> float:
    """Share of the model's points that stay on the model's surface (point-to-plane distance to the nearest
    model point within ``tol_m``) when the model turns ±``angle_deg`` about ``axis_obj`` (unit direction,
    a point on it; object frame, metres): about 1 for a surface of revolution about that axis (a can's
    spin), the share of the faces perpendicular to it for a box (its face normal)."""
    if len(model) == 0:
        return 0.0
    direction, centre = (np.asarray(a, np.float64) for a in axis_obj)
    points, normals = model.points, model.normals
    shares = []
    for sign in (1.0, -1.0):
        turned = (points - centre) @ rotation_about(direction, sign * np.radians(angle_deg)).T + centre
        _, nearest = model.tree.query(turned)
        off = np.abs(np.einsum("ij,ij->i", turned - points[nearest], normals[nearest]))
        shares.append(float(np.mean(off <= tol_m)))
    return min(shares)


def associate(points_cam: np.ndarray, model: ObjectModel, ob_in_cam: np.ndarray, gate_m: float
              ) -> tuple[np.ndarray, np.ndarray, float]:
    """Nearest model point of each frame point at pose ``ob_in_cam`` within ``gate_m``.

    Returns (indices of the matched frame points, indices of their model points, fitness = matched share).
    """
    if len(points_cam) == 0 or len(model) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), 0.0
    distance, index = model.tree.query(transform_points(invert_pose(ob_in_cam), points_cam),
                                       distance_upper_bound=gate_m)
    matched = np.flatnonzero(np.isfinite(distance))
    return matched, index[matched], len(matched) / len(points_cam)


def geometric_fit(points_cam: np.ndarray, model: ObjectModel, ob_in_cam: np.ndarray, gate_m: float
                  ) -> tuple[float, float]:
    """(fitness, inlier RMSE in metres) of frame points [N, 3] (camera) against the model at ``ob_in_cam``:
    the matched share within ``gate_m`` and the RMS point-to-plane distance of those matches."""
    frame_idx, model_idx, fitness = associate(points_cam, model, ob_in_cam, gate_m)
    if len(frame_idx) == 0:
        return 0.0, float("inf")
    in_obj = transform_points(invert_pose(ob_in_cam), points_cam[frame_idx])
    distance = ((in_obj - model.points[model_idx]) * model.normals[model_idx]).sum(axis=1)
    return fitness, float(np.sqrt(np.mean(distance ** 2)))


def icp_to_model(cloud_cam: o3d.geometry.PointCloud, model: ObjectModel, start: np.ndarray,
                 gates_m: tuple[float, ...]) -> np.ndarray:
    """Plain point-to-plane ICP (open3d) of the model onto a camera-frame cloud with normals, from
    ``start``; returns ob_in_cam. Coarse to fine over ``gates_m``."""
    pose = np.asarray(start, np.float64)
    for gate in gates_m:
        result = o3d.pipelines.registration.registration_icp(
            model.cloud, cloud_cam, gate, pose, o3d.pipelines.registration.TransformationEstimationPointToPlane(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=30))
        pose = np.asarray(result.transformation)
    return pose
