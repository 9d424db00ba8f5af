"""The 3DGS shape route: icosphere views, a mesh from the fitted Gaussians, the visual report."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import trimesh

from gtr.io.sequence import open_sequence
from gtr.metrics.shape import evaluate_shape
from gtr.recon.gaussian_mesh import (GaussianReconConfig, fit_keyframe_gaussians, gaussian_mesh, icosphere_views,
                                     outward_normals, smoothed_depth)
from gtr.recon.tsdf import TsdfConfig
from gtr.synth.generate import SynthSpec, generate_sequence
from gtr.synth.trajectory import TurntableTrajectory
from gtr.viz.report import render_gaussian_views, render_mesh_views, six_view_sheet, trajectory_plot, write_png


def test_icosphere_has_162_views_all_looking_at_the_centre():
    centre = np.array([0.01, -0.02, 0.03])
    config = GaussianReconConfig()
    K, poses = icosphere_views(centre, 0.1, config)
    assert poses.shape == (162, 4, 4)
    centre_cam = poses[:, :3, :3] @ centre + poses[:, :3, 3]
    pixels = centre_cam[:, :2] / centre_cam[:, 2:] * K[0, 0] + K[0, 2]
    np.testing.assert_allclose(pixels, (config.view_px - 1) / 2, atol=1e-6)
    distances = np.linalg.norm(centre_cam, axis=1)
    np.testing.assert_allclose(distances, distances[0])
    assert distances[0] * np.sin(np.deg2rad(config.fov_deg / 2)) > 0.1   # the 10 cm sphere fits the view
    np.testing.assert_allclose(np.linalg.det(poses[:, :3, :3]), 1.0, atol=1e-9)


@pytest.fixture(scope="module")
def turned_box(tmp_path_factory):
    spec = SynthSpec(object="box", frames=24, width=320, height=240,
                     trajectory=TurntableTrajectory(turn_deg=360.0, tilt_deg=90.0))
    return open_sequence(generate_sequence(spec, tmp_path_factory.mktemp("rec") / "box", progress=False))


@pytest.fixture(scope="module")
def fitted(turned_box):
    seq = turned_box
    frames = [(seq.rgb(i), seq.depth_m(i), seq.mask(i), seq.gt_poses()[i]) for i in range(0, len(seq), 2)]
    config = GaussianReconConfig(stride_px=3, fit_iterations=120, fit_downscale=1, subdivisions=1, view_px=160)
    return fit_keyframe_gaussians(frames, seq.K, config), config


def test_mesh_from_the_fitted_gaussians_matches_the_object(turned_box, fitted):
    gaussians, config = fitted
    mesh = gaussian_mesh(gaussians, TsdfConfig(voxel_m=0.003), config)
    metrics = evaluate_shape(mesh, trimesh.load(turned_box.gt_mesh_path, force="mesh"), samples=20000)
    assert metrics.chamfer_mm < 2.0 and metrics.f_score > 0.9, metrics
    assert mesh.visual.kind == "vertex"


def test_report_sheet_and_trajectory_are_not_blank(turned_box, fitted, tmp_path):
    gaussians, config = fitted
    mesh = gaussian_mesh(gaussians, TsdfConfig(voxel_m=0.003), config)
    centre, radius = mesh.bounds.mean(0), float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]) / 2)
    sheet = six_view_sheet({"3DGS": render_gaussian_views(gaussians, centre, radius, 96),
                            "mesh": render_mesh_views(mesh, centre, radius, 96)})
    path = write_png(tmp_path / "report.png", sheet)
    image = cv2.imread(str(path))
    assert image.shape == (2 * 96, 6 * 96, 3)
    for row in (image[:96], image[96:]):
        for col in range(6):
            tile = row[:, col * 96:(col + 1) * 96]
            drawn = (tile < 240).any(axis=2).mean()
            assert 0.05 < drawn < 0.9 and tile.std() > 20   # every view shows the object
    plot = trajectory_plot(turned_box.gt_poses(), turned_box.gt_poses())
    assert plot.shape[0] > 200 and (plot < 200).any(axis=2).mean() > 0.01


@pytest.fixture(scope="module")
def partial_box(tmp_path_factory):
    """A 60° turn of the box: its far side is never seen."""
    spec = SynthSpec(object="box", frames=16, width=320, height=240,
                     trajectory=TurntableTrajectory(turn_deg=60.0, tilt_deg=20.0))
    seq = open_sequence(generate_sequence(spec, tmp_path_factory.mktemp("partial") / "box", progress=False))
    frames = [(seq.rgb(i), seq.depth_m(i), seq.mask(i), seq.gt_poses()[i]) for i in range(0, len(seq), 3)]
    config = GaussianReconConfig(fit_iterations=150)
    return seq, frames, fit_keyframe_gaussians(frames, seq.K, config), config


def test_partial_scan_mesh_lies_on_the_object(partial_box):
    """Seen from behind, the seen surface would be fused again as a wrong back surface inside the box;
    one-sided Gaussians and skipping unobserved directions keep the mesh on the object."""
    seq, frames, gaussians, config = partial_box
    gt = trimesh.load(seq.gt_mesh_path, force="mesh")
    mesh = gaussian_mesh(gaussians, TsdfConfig(), config, keyframes=frames, keyframe_K=seq.K)
    metrics = evaluate_shape(mesh, gt, samples=20000)
    assert metrics.precision > 0.98 and metrics.recall > 0.45, metrics
    two_sided = dataclasses.replace(config, one_sided=False, max_view_gap_deg=60.0)
    before = evaluate_shape(gaussian_mesh(gaussians, TsdfConfig(), two_sided, keyframes=frames, keyframe_K=seq.K),
                            gt, samples=20000)
    assert before.precision < 0.8, before   # the failure this guards against is real on this scan


def test_outward_normals_face_the_cameras_that_saw_them(partial_box):
    seq, frames, gaussians, config = partial_box
    normals = outward_normals(gaussians, frames, seq.K, config)
    seen = np.linalg.norm(normals, axis=1) > 0.5
    assert seen.mean() > 0.9
    eyes = np.stack([np.linalg.inv(pose)[:3, 3] for *_, pose in frames])
    towards = eyes.mean(0) - gaussians.means.numpy()
    # Every surface of a 60° scan faces the mean camera position (the box is convex).
    assert (((towards * normals).sum(1) > 0)[seen]).mean() > 0.97


def test_smoothed_depth_keeps_holes_and_rejects_bad_sizes():
    depth = np.full((20, 20), 0.5, np.float32)
    depth[5, 5] = 0.0
    depth[10, 10] = 0.6   # a spike the median removes
    frame = (np.zeros((20, 20, 3), np.uint8), depth, np.ones((20, 20), bool), np.eye(4))
    (_, filtered, _, _), = smoothed_depth([frame], 5)
    assert filtered[5, 5] == 0.0 and abs(filtered[10, 10] - 0.5) < 1e-6
    with pytest.raises(ValueError, match="depth_median_px"):
        smoothed_depth([frame], 7)
