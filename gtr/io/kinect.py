"""Adapter for Kinect RGB-D folders of the slambook layout (``color/N.png``, ``depth/N.pgm``, ``pose.txt``).

A static scene seen by a moving camera is the same problem as a moving object seen by a static
camera: the scene is the "object", its frame is the world frame, so the GT ob_in_cam of frame t is
the inverse of the camera-to-world pose T_wc,t. A full-frame mask is written for every frame.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from gtr.errors import Problem, SequenceError
from gtr.geometry import invert_pose, make_pose
from gtr.io.writer import SequenceWriter, frame_name

# Intrinsics of the Kinect that recorded ../shared/data/kinect_room (its README).
KINECT_ROOM_K = np.array([[518.0, 0.0, 325.5], [0.0, 519.0, 253.5], [0.0, 0.0, 1.0]])


def read_tum_poses(path: Path) -> np.ndarray:
    """[N, 4, 4] camera-to-world poses from lines ``tx ty tz qx qy qz qw``."""
    if not path.is_file():
        raise SequenceError([Problem(path, "missing pose file")])
    poses = []
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            values = [float(v) for v in line.split()]
        except ValueError:
            raise SequenceError([Problem(path, f"line {line_no} has a non-numeric value")]) from None
        if len(values) != 7:
            raise SequenceError([Problem(path, f"line {line_no} needs 7 numbers (tx ty tz qx qy qz qw), got {len(values)}")])
        poses.append(make_pose(Rotation.from_quat(values[3:]).as_matrix(), np.array(values[:3])))
    return np.stack(poses)


def convert_kinect_folder(src: str | Path, dst: str | Path, K: np.ndarray = KINECT_ROOM_K) -> Path:
    """Convert a slambook-style Kinect folder into the gtr sequence layout at ``dst``."""
    src, dst = Path(src), Path(dst)
    if not src.is_dir():
        raise SequenceError([Problem(src, "Kinect folder does not exist")])
    colors = sorted((src / "color").glob("*.png"), key=lambda p: int(p.stem) if p.stem.isdigit() else p.stem)
    if not colors:
        raise SequenceError([Problem(src / "color", "contains no .png frame")])
    cam_to_world = read_tum_poses(src / "pose.txt")
    if len(cam_to_world) != len(colors):
        raise SequenceError([Problem(src / "pose.txt", f"has {len(cam_to_world)} poses for {len(colors)} frames")])
    writer = SequenceWriter(dst, K)
    for index, color_path in enumerate(colors):
        depth_path = src / "depth" / f"{color_path.stem}.pgm"
        color = cv2.imread(str(color_path), cv2.IMREAD_COLOR)
        depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
        if color is None:
            raise SequenceError([Problem(color_path, "cannot be decoded as an image")])
        if depth is None or depth.dtype != np.uint16:
            raise SequenceError([Problem(depth_path, "missing or not a 16-bit depth image")])
        mask = np.ones(depth.shape, dtype=bool)
        ob_in_cam = invert_pose(cam_to_world[index])
        writer.write(frame_name(index), cv2.cvtColor(color, cv2.COLOR_BGR2RGB), depth, mask, ob_in_cam)
    return dst
