"""gaussians.ply: INRIA layout, exact round trip, clear errors."""

from __future__ import annotations

import pytest
import torch

from gtr.splat.ply import PROPERTIES, read_gaussians_ply, write_gaussians_ply
from tests.splat.conftest import random_scene


def test_round_trip_is_exact(tmp_path):
    scene = random_scene(50)
    back = read_gaussians_ply(write_gaussians_ply(tmp_path / "gaussians.ply", scene))
    for name, tensor in scene.tensors().items():
        torch.testing.assert_close(getattr(back, name), tensor, rtol=0, atol=0)


def test_header_has_the_inria_properties_in_order(tmp_path):
    path = write_gaussians_ply(tmp_path / "g.ply", random_scene(3))
    header = path.read_bytes().split(b"end_header")[0].decode()
    names = [line.split()[-1] for line in header.splitlines() if line.startswith("property")]
    assert names == PROPERTIES
    assert len(names) == 62 and names[:3] == ["x", "y", "z"] and names[-4:] == ["rot_0", "rot_1", "rot_2", "rot_3"]
    assert "element vertex 3" in header and "binary_little_endian" in header


def test_f_rest_is_channel_major(tmp_path):
    scene = random_scene(2)
    scene.sh_rest.zero_()
    scene.sh_rest[:, 0, 1] = 7.0  # first coefficient of green
    path = write_gaussians_ply(tmp_path / "g.ply", scene)
    import numpy as np
    body = path.read_bytes().split(b"end_header\n")[1]
    table = np.frombuffer(body, "<f4").reshape(2, len(PROPERTIES))
    assert table[0, PROPERTIES.index("f_rest_15")] == 7.0


def test_bad_files_are_clear_errors(tmp_path):
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"not a ply\n")
    with pytest.raises(ValueError, match="not a PLY"):
        read_gaussians_ply(bad)
    path = write_gaussians_ply(tmp_path / "g.ply", random_scene(4))
    truncated = tmp_path / "short.ply"
    truncated.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(ValueError, match="truncated"):
        read_gaussians_ply(truncated)
