"""Small rigid-body and camera helpers.

Conventions (README "Input", conventions): metres, OpenCV pinhole camera (x right, y down, z forward),
poses are ``ob_in_cam`` 4x4 float64 matrices with ``x_cam = T @ x_obj``.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np
from scipy.spatial.transform import Rotation


def make_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """4x4 pose from a 3x3 rotation and a 3-vector translation (metres)."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = translation
    return pose


def invert_pose(pose: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (or a stack [..., 4, 4])."""
    rot = pose[..., :3, :3]
    trans = pose[..., :3, 3]
    inv = np.zeros_like(pose)
    inv[..., :3, :3] = np.swapaxes(rot, -1, -2)
    inv[..., :3, 3] = -np.einsum("...ji,...j->...i", rot, trans)
    inv[..., 3, 3] = 1.0
    return inv


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to points [N, 3]."""
    return points @ pose[:3, :3].T + pose[:3, 3]


def rotation_about(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """3x3 rotation of ``angle_rad`` about ``axis`` (any length)."""
    axis = np.asarray(axis, dtype=np.float64)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle_rad).as_matrix()


def geodesic_deg(rot_a: np.ndarray, rot_b: np.ndarray) -> np.ndarray:
    """Geodesic angle between rotations [..., 3, 3] in degrees (arccos argument clipped)."""
    rel = np.swapaxes(rot_a, -1, -2) @ rot_b
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def is_rigid(pose: np.ndarray, atol: float = 1e-6) -> bool:
    """True when ``pose`` is a finite 4x4 rigid transform (orthonormal, det +1, last row 0 0 0 1)."""
    pose = np.asarray(pose)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        return False
    rot = pose[:3, :3]
    return (
        np.allclose(rot.T @ rot, np.eye(3), atol=atol)
        and abs(np.linalg.det(rot) - 1.0) < atol
        and np.allclose(pose[3], [0, 0, 0, 1], atol=atol)
    )


def pixel_grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates (u, v), each [H, W] float64; pixel (0, 0) has its centre at (0, 0)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    return u, v


def backproject(depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Camera-frame points [N, 3] (metres) of pixels with depth > 0 (and inside ``mask``)."""
    valid = depth_m > 0
    if mask is not None:
        valid &= mask.astype(bool)
    v, u = np.nonzero(valid)
    z = depth_m[v, u].astype(np.float64)
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1)


def lift(points_px: np.ndarray, depth_m: np.ndarray, K: np.ndarray, max_step_m: float = 0.01
         ) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame 3D points [N, 3] of sub-pixel positions [N, 2] and a validity mask [N].

    Depth is interpolated bilinearly from the four surrounding pixels (on slanted surfaces rounding to
    the nearest pixel costs millimetres); a point is valid when those four depths are > 0 and span
    less than ``max_step_m`` (no depth edge under it).
    """
    h, w = depth_m.shape
    u = np.clip(points_px[:, 0].astype(np.float64), 0, w - 1.001)
    v = np.clip(points_px[:, 1].astype(np.float64), 0, h - 1.001)
    u0 = np.floor(u).astype(int)
    v0 = np.floor(v).astype(int)
    fu, fv = u - u0, v - v0
    d00, d01 = depth_m[v0, u0], depth_m[v0, u0 + 1]
    d10, d11 = depth_m[v0 + 1, u0], depth_m[v0 + 1, u0 + 1]
    corners = np.stack([d00, d01, d10, d11], axis=1).astype(np.float64)
    valid = (corners > 0).all(axis=1) & ((corners.max(axis=1) - corners.min(axis=1)) < max_step_m)
    z = (d00 * (1 - fu) + d01 * fu) * (1 - fv) + (d10 * (1 - fu) + d11 * fu) * fv
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1), valid


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates [N, 2] (u, v) of camera-frame points [N, 3] with z > 0."""
    z = points_cam[:, 2]
    u = K[0, 0] * points_cam[:, 0] / z + K[0, 2]
    v = K[1, 1] * points_cam[:, 1] / z + K[1, 2]
    return np.stack([u, v], axis=1)


def canonical_first_pose(depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The object frame of README "Input", conventions: T_0 = [I | centroid of frame 0's masked 3D points]."""
    points = backproject(depth_m, K, mask)
    if len(points) == 0:
        raise ValueError("first-frame mask has no pixel with valid depth")
    return make_pose(np.eye(3), points.mean(axis=0))


def look_at(eye: np.ndarray, target: np.ndarray, down_hint: np.ndarray = np.array([0.0, 1.0, 0.0])) -> np.ndarray:
    """Object-in-camera 4x4 of an OpenCV camera at ``eye`` (object frame, metres) looking at ``target``,
    its image y axis as close to ``down_hint`` as the viewing direction allows."""
    forward = np.asarray(target, np.float64) - np.asarray(eye, np.float64)
    forward /= np.linalg.norm(forward)
    hint = np.asarray(down_hint, np.float64)
    if abs(float(forward @ hint)) > 0.99 * np.linalg.norm(hint):  # looking along the hint: pick another
        hint = np.array([0.0, 0.0, 1.0]) if abs(forward[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    right = np.cross(hint, forward)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    cam_to_obj = np.eye(4)
    cam_to_obj[:3, :3] = np.stack([right, down, forward], axis=1)
    cam_to_obj[:3, 3] = eye
    return invert_pose(cam_to_obj)


def subsample(points: np.ndarray, at_most: int, seed: int = 0) -> np.ndarray:
    """At most ``at_most`` of the rows of ``points``, a seeded draw without replacement (all of them, in order,
    when there are no more): the same input gives the same subset whatever ran before in the process."""
    if len(points) <= at_most:
        return points
    return points[np.random.default_rng(seed).choice(len(points), at_most, replace=False)]


def ransac_plane(points: np.ndarray, tol_m: float, rng: np.random.Generator, trials: int = 300
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The plane (n, d), n·x + d = 0 with |n| = 1, that holds most of ``points`` [P, 3] within ``tol_m``,
    and the inlier flags [P]. Seeded RANSAC over point triples scored by the truncated squared distance
    (MSAC), then three reweighted least-squares fits (Tukey weights of scale ``tol_m``): a plain fit to every
    point within ``tol_m`` is tilted by the few that lie 3–5 mm off it. Development box s1006's table from
    frame 0 (noise free): 0.003° and 0.007 mm from the generator's plane; a plain fit to the inliers 0.4°
    and 3.7 mm; open3d's ``segment_plane`` 0.035° and 0.35 mm. Seeded and single-threaded, so the same
    frame always gives the same plane: open3d's draws from one process-wide generator, so its plane
    depends on what ran before in the process (two calls on one frame 0.03° apart, box s1000)."""
    triples = points[rng.integers(0, len(points), (trials, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = np.linalg.norm(normals, axis=1)
    usable = length > 1e-9
    normals = normals[usable] / length[usable, None]
    offsets = -np.einsum("ij,ij->i", normals, triples[usable, 0])
    cost = np.minimum((points @ normals.T + offsets) ** 2, tol_m ** 2).sum(axis=0)
    best = int(np.argmin(cost))
    normal, offset = normals[best], float(offsets[best])
    for _ in range(3):
        residual = points @ normal + offset
        weight = np.clip(1.0 - (residual / tol_m) ** 2, 0.0, None) ** 2
        if weight.sum() < 3:
            break
        centre = (weight[:, None] * points).sum(0) / weight.sum()
        spread = (weight[:, None] * (points - centre)).T @ (points - centre)
        normal = np.linalg.eigh(spread)[1][:, 0]
        offset = float(-normal @ centre)
    return np.append(normal, offset), np.abs(points @ normal + offset) < tol_m


def dominant_planes(points: np.ndarray, tol_m: float, min_share: float, rng: np.random.Generator,
                    at_most: int = 3) -> Iterator[np.ndarray]:
    """Up to ``at_most`` planes (n, d) of ``points`` [P, 3], largest first (:func:`ransac_plane`, each
    one's inliers removed before the next), while each holds at least ``min_share`` of all the points."""
    remaining = points
    for _ in range(at_most):
        if len(remaining) < min_share * len(points):
            return
        plane, inliers = ransac_plane(remaining, tol_m, rng)
        if inliers.sum() < min_share * len(points):
            return
        yield plane
        remaining = remaining[~inliers]
