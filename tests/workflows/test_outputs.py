"""Run-folder files users hand on: the TUM trajectory."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from workflows.outputs import write_tum_trajectory


def test_tum_trajectory_round_trips_the_poses_and_keeps_frame_id_gaps(tmp_path):
    rng = np.random.default_rng(0)
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(size=(3, 3))).as_matrix()
    poses[:, :3, 3] = rng.normal(size=(3, 3))
    write_tum_trajectory(tmp_path / "t.txt", ["000000", "000001", "000004"], poses)
    lines = (tmp_path / "t.txt").read_text().splitlines()
    assert lines[0].startswith("#") and len(lines) == 4
    table = np.loadtxt(tmp_path / "t.txt")
    np.testing.assert_allclose(table[:, 0], [0.0, 1 / 30, 4 / 30])
    np.testing.assert_allclose(table[:, 1:4], poses[:, :3, 3], atol=1e-8)
    back = Rotation.from_quat(table[:, 4:]).as_matrix()  # scalar-last, as TUM writes it
    np.testing.assert_allclose(back, poses[:, :3, :3], atol=1e-7)
    write_tum_trajectory(tmp_path / "named.txt", ["a", "b", "c"], poses, fps=10.0)
    np.testing.assert_allclose(np.loadtxt(tmp_path / "named.txt")[:, 0], [0.0, 0.1, 0.2])
