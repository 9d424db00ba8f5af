"""Synthetic generator: accuracy of rendered depth against the GT mesh, layout, determinism, noise."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from gtr.geometry import backproject, geodesic_deg, invert_pose, transform_points
from gtr.io.sequence import open_sequence
from gtr.metrics.shape import distances_to_surface
from gtr.synth.generate import SynthSpec, generate_sequence
from gtr.synth.objects import PROCEDURAL_OBJECTS, make_object
from gtr.synth.trajectory import TurntableTrajectory


@pytest.mark.parametrize("name", PROCEDURAL_OBJECTS)
def test_noise_free_depth_lies_on_gt_mesh_within_1mm(name, tmp_path):
    seq = open_sequence(generate_sequence(SynthSpec(object=name, frames=8), tmp_path / name, progress=False))
    gt_mesh = trimesh.load(seq.gt_mesh_path, force="mesh")
    assert gt_mesh.is_watertight
    for index in (0, 3, 7):  # start, mid-turn, tilted to show the bottom
        mask = seq.mask(index)
        assert mask.sum() > 2000, (name, index, mask.sum())
        assert (seq.depth_m(index)[mask] > 0).all()
        points_obj = transform_points(invert_pose(seq.gt_pose(index)), backproject(seq.depth_m(index), seq.K, mask))
        distance = distances_to_surface(points_obj, gt_mesh)
        assert distance.max() < 0.001, (name, index, distance.max())


def test_ycb_mesh_renders_on_its_surface(shared_data, tmp_path):
    spec = SynthSpec(object="ycb:TomatoSoupCan", frames=4, ycb_dir=str(shared_data / "ycb"))
    seq = open_sequence(generate_sequence(spec, tmp_path / "ycb", progress=False))
    gt_mesh = trimesh.load(seq.gt_mesh_path, force="mesh")
    points = transform_points(invert_pose(seq.gt_pose(2)), backproject(seq.depth_m(2), seq.K, seq.mask(2)))
    assert len(points) > 2000 and distances_to_surface(points, gt_mesh).max() < 0.001


def test_layout_and_metadata(small_sequence):
    for sub in ("rgb", "depth", "masks", "annotated_poses"):
        assert len(list((small_sequence / sub).iterdir())) == 6
    info = json.loads((small_sequence / "synth.json").read_text())
    assert info["spec"]["object"] == "box" and info["object"]["appearance"] == "high"
    assert np.loadtxt(small_sequence / "cam_K.txt").shape == (3, 3)


def test_same_seed_same_sequence(tmp_path):
    a = generate_sequence(SynthSpec(object="can", frames=3, width=160, height=120), tmp_path / "a", progress=False)
    b = generate_sequence(SynthSpec(object="can", frames=3, width=160, height=120), tmp_path / "b", progress=False)
    c = generate_sequence(SynthSpec(object="can", frames=3, width=160, height=120, seed=1), tmp_path / "c",
                          progress=False)
    sa, sb, sc = open_sequence(a), open_sequence(b), open_sequence(c)
    np.testing.assert_array_equal(sa.rgb(2), sb.rgb(2))
    np.testing.assert_array_equal(sa.depth_mm(2), sb.depth_mm(2))
    assert not np.array_equal(sa.rgb(2), sc.rgb(2))


def test_realistic_noise(tmp_path):
    clean = open_sequence(generate_sequence(SynthSpec(object="drill", frames=3), tmp_path / "clean", progress=False))
    noisy = open_sequence(generate_sequence(SynthSpec(object="drill", frames=3, noise="real"), tmp_path / "noisy",
                                            progress=False))
    d_clean, d_noisy = clean.depth_m(1), noisy.depth_m(1)
    both = (d_clean > 0) & (d_noisy > 0) & clean.mask(1)
    diff = d_noisy[both] - d_clean[both]
    # Axial noise of ~1.2 mm at 0.5 m (plus mm quantisation), unbiased.
    assert 0.0008 < diff.std() < 0.0025 and abs(diff.mean()) < 0.0003
    dropped = (d_clean > 0) & (d_noisy == 0)
    assert 0.001 < dropped.mean() < 0.05  # edge dropout and speckle holes
    assert clean.mask(1).sum() != noisy.mask(1).sum()  # jittered mask
    np.testing.assert_array_equal(clean.mask(0), noisy.mask(0))  # the user's first mask stays exact
    # The exact masks of the jittered frames are kept for evaluation (the bench's mask IoU).
    from workflows.heldout import true_mask
    assert not (noisy.root / "masks_true" / f"{noisy.frame_ids[0]}.png").exists()
    np.testing.assert_array_equal(true_mask(noisy, 1), clean.mask(1))
    np.testing.assert_array_equal(true_mask(clean, 1), clean.mask(1))
    rgb_diff = np.abs(noisy.rgb(1).astype(int) - clean.rgb(1).astype(int))
    assert 1.0 < rgb_diff.mean() < 12.0


def test_turntable_trajectory():
    traj = TurntableTrajectory()
    poses = traj.poses(120)
    yaw, tilt = traj.angles(120)
    assert yaw[90] == pytest.approx(2 * np.pi) and yaw[45] == pytest.approx(np.pi)
    assert np.all(tilt[:91] == 0) and tilt[-1] == pytest.approx(-np.radians(110))
    # A full turn returns to the start orientation; the tilt then turns the object 110 degrees.
    assert geodesic_deg(poses[0, :3, :3], poses[90, :3, :3]) < 1e-4
    assert geodesic_deg(poses[0, :3, :3], poses[-1, :3, :3]) == pytest.approx(110, abs=1e-4)
    assert np.allclose(np.linalg.norm(poses[:, :3, 3], axis=1), 0.5, atol=0.035)


def test_unknown_object_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown object 'teapot'"):
        make_object("teapot")
    with pytest.raises(ValueError, match="noise must be"):
        SynthSpec(noise="loud")
