"""What the tracker keeps between frames (keyframes) and within one (the frame being tracked), and the
small pose helpers its stages share. Poses are object-in-camera 4x4 (OpenCV camera, metres).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from gtr.geometry import invert_pose
from gtr.tracking.features import Keypoints
from gtr.tracking.direct import PhotometricTarget
from gtr.pgo.graph import EdgeMatches


@dataclass
class Keyframe:
    """A keyframe: its pose, tracking image, depth, mask, query points and their camera-frame 3D."""

    index: int
    ob_in_cam: np.ndarray
    track_image: np.ndarray
    dense_image: np.ndarray
    depth_m: np.ndarray
    mask: np.ndarray
    keypoints: Keypoints          # all SIFT keypoints with valid depth (re-localisation)
    keypoints_xyz: np.ndarray     # [N, 3] camera frame
    query_px: np.ndarray          # [Q, 2] informative query points (SIFT keypoints and corners)
    query_xyz: np.ndarray         # [Q, 3] their camera-frame 3D points
    query_tensors: np.ndarray     # [Q, 3] structure tensors at the query points
    photometric: PhotometricTarget  # strong-gradient pixels for the joint refinement
    low_texture: bool
    geometric_complexity: float
    edge: EdgeMatches | None = None  # tracked matches from the previous keyframe (nodes: keyframe list indices)
    gray: np.ndarray | None = None                # kept for the static background of print images
    spin_target: PhotometricTarget | None = None  # samples of its print image (spin scan)
    rgb: np.ndarray | None = None                 # kept when moving shadows are looked for (shadow_ratio > 0)


@dataclass
class TrackedFrame:
    """One frame while it is tracked: its images, features, flags and what the stages found."""

    rgb: np.ndarray
    depth_m: np.ndarray
    mask: np.ndarray
    gray: np.ndarray
    track_image: np.ndarray
    dense_image: np.ndarray
    photo_image: np.ndarray
    keypoints: Keypoints
    complexity: float
    low_texture: bool
    flags: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    cloud: o3d.geometry.PointCloud | None = None  # the masked depth as a cloud, once refinement built it
    confidence: float = float("nan")
    print_image: np.ndarray | None = None  # its print image, when the spin scan made one
    blind_axis: np.ndarray | None = None   # unit camera-frame rotation axis the geometry could not see
    spin_blind: bool | None = None         # the refinement's geometry could not see some rotation (None: not refined)
    matches: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (kf px, kf depth m, frame px) used
    occluder: np.ndarray | None = None     # [H, W] bool: what lies in front of the object
    # (plain ICP from the motion prediction: (points, ob_in_cam) or None), once the pose checks computed it
    prediction_icp: tuple[tuple[np.ndarray, np.ndarray] | None] | None = None


def mean_motion(poses: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(camera-frame rotation vector, object-centre displacement) per frame from the first to the last pose."""
    steps = len(poses) - 1
    motion = poses[-1] @ invert_pose(poses[0])  # camera-frame motion over the window
    rotvec = Rotation.from_matrix(motion[:3, :3]).as_rotvec() / steps
    return rotvec, (poses[-1][:3, 3] - poses[0][:3, 3]) / steps


def object_centroid(depth_m: np.ndarray, mask: np.ndarray, K: np.ndarray, stride: int = 4) -> np.ndarray | None:
    """Camera-frame centroid (metres) of the masked depth pixels (every ``stride``-th), or None."""
    v, u = np.nonzero(mask & (depth_m > 0))
    if len(u) == 0:
        return None
    v, u = v[::stride], u[::stride]
    z = depth_m[v, u]
    return np.array([np.mean((u - K[0, 2]) * z / K[0, 0]), np.mean((v - K[1, 2]) * z / K[1, 1]), np.mean(z)])


def observable_deg(motion: np.ndarray, blind_axis: np.ndarray | None) -> float:
    """Rotation of the 4x4 ``motion`` (degrees), without its component about the unit ``blind_axis``."""
    rotvec = Rotation.from_matrix(motion[:3, :3]).as_rotvec()
    if blind_axis is not None:
        rotvec = rotvec - (rotvec @ blind_axis) * blind_axis
    return float(np.degrees(np.linalg.norm(rotvec)))


def unique_points(points: np.ndarray, min_distance_px: float = 2.0) -> np.ndarray:
    """Drop points within ``min_distance_px`` of an earlier one (SIFT repeats a keypoint per orientation)."""
    if len(points) == 0:
        return points
    cells = np.round(points / min_distance_px).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    return points[np.sort(first)]
