"""Depth lifting, model association, geometric complexity — against synthetic GT."""

from __future__ import annotations

import numpy as np

from gtr.geometry import invert_pose, transform_points
from gtr.tracking.object_model import (ObjectModel, associate, denoised_depth, frame_cloud, geometric_complexity, lift,
                                      view_cosines)

K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])


def test_lift_interpolates_a_slanted_plane_exactly():
    v, u = np.mgrid[0:240, 0:320].astype(np.float64)
    depth = (0.5 + 0.001 * u).astype(np.float32)  # z grows 1 mm per pixel to the right
    points, valid = lift(np.array([[100.25, 50.5], [200.75, 60.0]]), depth, K)
    assert valid.all()
    np.testing.assert_allclose(points[:, 2], [0.60025, 0.70075], atol=1e-6)
    # A depth edge under the point makes it invalid.
    depth[:, 150:] += 0.05
    assert not lift(np.array([[149.5, 50.0]]), depth, K)[1][0]


def test_view_cosine_is_one_facing_and_small_edge_on():
    facing = np.full((240, 320), 0.5, np.float32)
    assert view_cosines(np.array([[160.0, 120.0]]), facing, K)[0] > 0.999
    u = np.arange(320, dtype=np.float32)
    slanted = np.tile(0.5 + 0.02 * (u - 160), (240, 1)).astype(np.float32)  # ~80° off-axis
    assert view_cosines(np.array([[160.0, 120.0]]), slanted, K)[0] < 0.3


def test_association_recovers_matches_at_the_true_pose(box_sequence):
    seq = box_sequence
    model = ObjectModel(0.003)
    model.add(frame_cloud(seq.depth_m(0), seq.K, seq.mask(0), 0.003), seq.gt_pose(0))
    cloud = frame_cloud(seq.depth_m(1), seq.K, seq.mask(1), 0.003)
    frame_idx, model_idx, fitness = associate(np.asarray(cloud.points), model, seq.gt_pose(1), 0.004)
    assert fitness > 0.85
    gap = transform_points(invert_pose(seq.gt_pose(1)), np.asarray(cloud.points)[frame_idx]) - model.points[model_idx]
    assert np.median(np.abs((gap * model.normals[model_idx]).sum(axis=1))) < 0.0005


def test_geometric_complexity_orders_box_below_dino(box_sequence, tmp_path):
    from gtr.io.sequence import open_sequence
    from gtr.synth.generate import SynthSpec, generate_sequence

    dino = open_sequence(generate_sequence(SynthSpec(object="dino", frames=2, width=320, height=240),
                                           tmp_path / "dino", progress=False))
    flat = geometric_complexity(frame_cloud(box_sequence.depth_m(0), box_sequence.K, box_sequence.mask(0), 0.003), 0.01)
    curved = geometric_complexity(frame_cloud(dino.depth_m(0), dino.K, dino.mask(0), 0.003), 0.01)
    assert 0 <= flat < curved < 1 / 3, (flat, curved)


def test_geometric_complexity_on_denoised_depth_reads_the_shape_not_the_sensor_noise(tmp_path):
    """On raw depth with sensor noise the box measures as curved as the dino (4-10x its noise-free value);
    after the tracker's bilateral filter noisy and noise-free frames measure alike and the box stays below
    the dino (320x240, where 1.6 mm is one pixel: the filter averages least)."""
    from gtr.io.sequence import open_sequence
    from gtr.synth.generate import SynthSpec, generate_sequence

    raw, denoised = {}, {}
    for name in ("box", "dino"):
        for noise in ("none", "real"):
            seq = open_sequence(generate_sequence(SynthSpec(object=name, frames=2, width=320, height=240,
                                                            noise=noise), tmp_path / f"{name}_{noise}", progress=False))
            depth, mask = seq.depth_m(0), seq.mask(0)
            raw[name, noise] = geometric_complexity(frame_cloud(depth, seq.K, mask, 0.003), 0.01)
            smoothed = denoised_depth(depth, mask, seq.K, 0.0016)
            denoised[name, noise] = geometric_complexity(frame_cloud(smoothed, seq.K, mask, 0.003), 0.01)
    assert raw["box", "real"] > max(3 * raw["box", "none"], raw["dino", "none"]), raw
    for name in ("box", "dino"):
        assert denoised[name, "none"] < denoised[name, "real"] < 1.8 * denoised[name, "none"], denoised
    assert denoised["box", "real"] < denoised["dino", "none"], denoised


def test_denoised_depth_keeps_depth_edges_and_holes():
    rng = np.random.default_rng(3)
    depth = np.full((120, 160), 0.5, np.float32)
    depth[:, 80:] = 0.55                                    # a 5 cm step
    depth[40:50, 20:30] = 0.0                               # a hole
    noisy = (depth + rng.normal(scale=0.0013, size=depth.shape) * (depth > 0)).astype(np.float32)
    mask = np.ones(depth.shape, bool)
    out = denoised_depth(noisy, mask, K, 0.0016)            # 1 px at 0.5 m with fx = 300
    assert (out[40:50, 20:30] == 0).all()
    inner = np.s_[55:-5, 5:75], np.s_[55:-5, 85:-5]
    for region, true in zip(inner, (0.5, 0.55)):
        assert np.std(out[region] - true) < 0.6 * np.std(noisy[region] - true)
    assert np.abs(out[:, 79] - 0.5).max() < 0.004 and np.abs(out[:, 80] - 0.55).max() < 0.004  # no bleed over the step
    np.testing.assert_array_equal(denoised_depth(noisy, mask, K, 0.0), noisy)


def _model_of(points: np.ndarray, normals: np.ndarray) -> ObjectModel:
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.normals = o3d.utility.Vector3dVector(normals)
    model = ObjectModel(0.003)
    model.add(cloud, np.eye(4))
    return model


def test_revolution_share_tells_a_can_from_a_box_seen_face_on():
    """A can's mantle (half of it, as a partial model is) turns onto itself about its axis, also 1.5 mm
    off it; a box (two faces, the front one perpendicular to the axis) keeps only that face."""
    from gtr.tracking.object_model import revolution_share

    rng = np.random.default_rng(0)
    angle, height = rng.uniform(0, np.pi, 4000), rng.uniform(-0.05, 0.05, 4000)
    radial = np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], axis=1)
    can = _model_of(0.033 * radial + np.stack([0 * angle, 0 * angle, height], axis=1), radial)
    axis = np.array([0.0, 0.0, 1.0])
    assert revolution_share(can, (axis, np.zeros(3))) > 0.97
    assert revolution_share(can, (axis, np.array([0.0015, 0.0, 0.0]))) > 0.9
    a, b = rng.uniform(-0.05, 0.05, (2, 3000))
    front = np.stack([a, b, np.full_like(a, -0.03)], axis=1)          # the face perpendicular to z
    side = np.stack([np.full_like(a, 0.05), a, 0.03 * b / 0.05], axis=1)  # a face along z
    normals = np.vstack([np.tile([0.0, 0.0, -1.0], (3000, 1)), np.tile([1.0, 0.0, 0.0], (3000, 1))])
    box = _model_of(np.vstack([front, side]), normals)
    share = revolution_share(box, (axis, np.zeros(3)))
    assert 0.3 < share < 0.75  # the front face stays, the side face leaves its plane
