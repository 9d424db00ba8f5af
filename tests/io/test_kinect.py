"""Real Kinect frames (../shared/data/kinect_room): conversion, millimetre depth, pose convention."""

from __future__ import annotations

import numpy as np
import pytest

from gtr.geometry import backproject, invert_pose, project, transform_points
from gtr.io.kinect import convert_kinect_folder
from gtr.io.sequence import open_sequence


@pytest.fixture(scope="module")
def kinect_sequence(shared_data, tmp_path_factory):
    return open_sequence(convert_kinect_folder(shared_data / "kinect_room", tmp_path_factory.mktemp("kinect")))


def test_converted_frames_read_back(kinect_sequence):
    seq = kinect_sequence
    assert len(seq) == 5 and (seq.width, seq.height) == (640, 480)
    assert not seq.warnings, seq.warnings  # real millimetre depth passes the unit check
    depth = seq.depth_m(0)
    assert 1.0 < np.median(depth[depth > 0]) < 4.0  # a room seen from a hand-held camera
    assert seq.mask(0).all()


def _relative_depth_residual(seq, cam0_to_camt: np.ndarray, t: int) -> float:
    """Median |observed - predicted| / observed depth of frame 0's points moved into frame t."""
    points = transform_points(cam0_to_camt, backproject(seq.depth_m(0), seq.K)[::20])
    uv = np.round(project(points, seq.K)).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < seq.width) & (uv[:, 1] >= 0) & (uv[:, 1] < seq.height) & (points[:, 2] > 0)
    observed = seq.depth_m(t)[uv[inside, 1], uv[inside, 0]]
    valid = observed > 0
    return float(np.median(np.abs(observed[valid] - points[inside, 2][valid]) / observed[valid]))


def test_gt_poses_reproject_depth_between_frames(kinect_sequence):
    """Frame 0's points, moved through the GT object-in-camera poses, land on frame t's depth.

    The GT comes from a reconstruction and the camera moves up to 1.4 m, so the bound is loose
    (measured: 2.8-5.0 % median relative residual); the inverse convention or no motion gives 27-43 %.
    """
    seq = kinect_sequence
    for t in range(1, len(seq)):
        right = seq.gt_pose(t) @ invert_pose(seq.gt_pose(0))
        wrong = invert_pose(seq.gt_pose(t)) @ seq.gt_pose(0)
        residual = _relative_depth_residual(seq, right, t)
        assert residual < 0.06, (t, residual)
        assert residual < 0.25 * _relative_depth_residual(seq, wrong, t)
        assert residual < 0.25 * _relative_depth_residual(seq, np.eye(4), t)
