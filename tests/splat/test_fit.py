"""Initialisation from RGB-D and fitting re-render a synthetic frame."""

from __future__ import annotations

import numpy as np
import torch

from gtr.splat.fit import masked_psnr
from gtr.splat.gaussians import Gaussians, matrix_to_quat, quat_to_matrix
from gtr.splat.rasterize import rasterize
from gtr.geometry import rotation_about


def test_initialisation_alone_is_a_usable_model(first_frame_fit):
    initial, _, view = first_frame_fit
    out = rasterize(initial, view.ob_in_cam, view.K, view.crop)
    mask = view.cropped(view.mask)
    assert masked_psnr(out, view) > 18.0
    assert float(out.alpha[mask].mean()) > 0.95
    depth_err = (out.expected_depth - view.cropped(view.depth)).abs()[mask]
    assert float(depth_err.median()) < 1e-3


def test_fitted_model_rerenders_its_frame_at_30_db(first_frame_fit):
    initial, result, view = first_frame_fit
    out = rasterize(result.gaussians, view.ob_in_cam, view.K, view.crop)
    assert masked_psnr(out, view) >= 30.0
    assert result.losses[-1] < 0.5 * result.losses[0]
    assert len(result.gaussians) <= len(initial)


def test_transformed_gaussians_render_the_same_from_the_moved_camera(first_frame_fit):
    _, result, view = first_frame_fit
    move = np.eye(4)
    move[:3, :3] = rotation_about(np.array([0.3, 1.0, 0.2]), 0.4)
    move[:3, 3] = [0.01, -0.02, 0.03]
    moved = result.gaussians.transformed(move)
    pose = view.ob_in_cam @ torch.as_tensor(np.linalg.inv(move), dtype=torch.float32)
    a = rasterize(result.gaussians, view.ob_in_cam, view.K, view.crop)
    b = rasterize(moved, pose, view.K, view.crop)
    difference = (a.rgb - b.rgb).abs()
    # Float rounding may flip a depth-order tie or an alpha cut-off at a few pixels; nothing else may move.
    assert float((difference > 2e-3).float().mean()) < 1e-3 and float(difference.mean()) < 1e-4


def test_quaternion_matrix_round_trip():
    rot = torch.as_tensor(rotation_about(np.array([1.0, -2.0, 0.5]), 2.5))
    torch.testing.assert_close(quat_to_matrix(matrix_to_quat(rot)[None])[0], rot)
    assert isinstance(Gaussians.empty(), Gaussians) and len(Gaussians.empty()) == 0


def test_thinning_keeps_one_gaussian_per_voxel_the_one_nearest_its_centre():
    voxel = 0.002
    rng = np.random.default_rng(0)
    centres = (rng.integers(-20, 20, size=(200, 3)) + 0.5) * voxel
    centres = np.unique(centres, axis=0)
    # Each cube holds its exact centre plus three samples up to 0.4 voxels off it, in a shuffled order.
    offsets = rng.uniform(-0.4, 0.4, size=(len(centres), 3, 3)) * voxel
    means = np.concatenate([centres[:, None], centres[:, None] + offsets], 1).reshape(-1, 3)
    order = rng.permutation(len(means))
    tag = np.tile([1.0, 0.0, 0.0, 0.0], len(centres))[order]   # 1 on the cube centres
    n = len(means)
    gaussians = Gaussians(means=torch.as_tensor(means[order], dtype=torch.float32),
                          log_scales=torch.zeros(n, 3), quats=torch.tile(torch.tensor([1.0, 0, 0, 0]), (n, 1)),
                          opacity_logits=torch.as_tensor(tag, dtype=torch.float32), sh_dc=torch.zeros(n, 3),
                          sh_rest=torch.zeros(n, 15, 3))
    thinned = gaussians.thinned(voxel)
    assert len(thinned) == len(centres)
    assert bool((thinned.opacity_logits == 1.0).all())        # the centre sample won in every cube
    cells = np.floor(thinned.means.numpy() / voxel)
    assert len(np.unique(cells, axis=0)) == len(centres)
    assert gaussians.thinned(0.0) is gaussians
