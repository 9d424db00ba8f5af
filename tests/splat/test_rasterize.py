"""Rasterizer: the compiled kernel, the packed torch reference and the naive dense version agree."""

from __future__ import annotations

import pytest
import pypose as pp
import torch

from gtr.splat import kernel
from gtr.splat.rasterize import Crop, rasterize, rasterize_dense
from tests.splat.conftest import camera, random_scene

needs_kernel = pytest.mark.skipif(not kernel.available(), reason="no C compiler for the compositing kernel")


def _leaves(scene):
    return [scene.means, scene.log_scales, scene.quats, scene.opacity_logits, scene.sh_dc]


def _outputs_and_grads(fn, scene, pose, seed=1):
    out = fn()
    g = torch.Generator().manual_seed(seed)
    loss = sum((t * torch.randn(t.shape, generator=g, dtype=t.dtype)).sum() for t in (out.rgb, out.depth, out.alpha))
    return out, torch.autograd.grad(loss, _leaves(scene) + [pose])


def _scene_with_grads(n, dtype=torch.float32):
    scene = random_scene(n, dtype=dtype)
    for t in _leaves(scene):
        t.requires_grad_(True)
    K, pose = camera(64, dtype=dtype)
    return scene, K, pose.requires_grad_(True)


def test_packed_torch_matches_dense_forward_and_backward():
    scene, K, pose = _scene_with_grads(300, torch.float64)
    crop = Crop(3, 5, 60, 50)
    a, ga = _outputs_and_grads(lambda: rasterize(scene, pose, K, crop, tile=4, backend="torch"), scene, pose)
    b, gb = _outputs_and_grads(lambda: rasterize_dense(scene, pose, K, crop), scene, pose)
    torch.testing.assert_close(a.rgb, b.rgb)
    torch.testing.assert_close(a.depth, b.depth)
    torch.testing.assert_close(a.alpha, b.alpha)
    for x, y in zip(ga, gb):
        torch.testing.assert_close(x, y)


@needs_kernel
def test_kernel_matches_torch_reference_forward_and_backward():
    scene, K, pose = _scene_with_grads(400)
    crop = Crop(3, 5, 60, 50)
    a, ga = _outputs_and_grads(lambda: rasterize(scene, pose, K, crop, backend="kernel"), scene, pose)
    b, gb = _outputs_and_grads(lambda: rasterize(scene, pose, K, crop, backend="torch"), scene, pose)
    assert a.alpha.max() > 0.5  # a scene that actually overlaps
    torch.testing.assert_close(a.rgb, b.rgb, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(a.depth, b.depth, atol=1e-5, rtol=1e-4)
    for x, y in zip(ga, gb):
        torch.testing.assert_close(x, y, atol=1e-4 * float(y.abs().max()), rtol=1e-3)


def test_gradcheck_float64_parameters_and_pose_tangent():
    scene = random_scene(12, seed=3, dtype=torch.float64)
    K, base = camera(16, dtype=torch.float64)
    crop = Crop.full(16, 16)

    def rendered(means, log_scales, opacity_logits, sh_dc, xi):
        moved = type(scene)(means, log_scales, scene.quats, opacity_logits, sh_dc, scene.sh_rest)
        pose = pp.se3(xi).Exp().matrix() @ base
        out = rasterize(moved, pose, K, crop, tile=4, backend="torch")
        return out.rgb, out.depth, out.alpha

    inputs = [t.clone().requires_grad_(True) for t in (scene.means, scene.log_scales, scene.opacity_logits, scene.sh_dc)]
    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(rendered, (*inputs, xi), eps=1e-6, atol=1e-5, rtol=1e-3)


@needs_kernel
def test_crop_equals_window_of_full_render():
    scene = random_scene(500)
    K, pose = camera(64)
    full = rasterize(scene, pose, K, Crop.full(64, 64))
    part = rasterize(scene, pose, K, Crop(10, 20, 41, 47))
    torch.testing.assert_close(part.rgb, full.rgb[20:47, 10:41], atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(part.depth, full.depth[20:47, 10:41], atol=1e-6, rtol=1e-5)


def test_gaussians_behind_the_near_plane_are_not_drawn():
    scene = random_scene(200)
    K, pose = camera(32, distance_m=0.2)
    pose_behind = pose.clone()
    pose_behind[2, 3] = -0.2
    assert float(rasterize(scene, pose, K, Crop.full(32, 32)).alpha.max()) > 0.5
    assert float(rasterize(scene, pose_behind, K, Crop.full(32, 32)).alpha.max()) == 0.0


def test_depth_of_an_opaque_gaussian_is_its_camera_z():
    scene = random_scene(1)
    scene.means.zero_()
    scene.log_scales.fill_(float(torch.log(torch.tensor(0.01))))
    scene.opacity_logits.fill_(10.0)
    K, pose = camera(32, distance_m=0.3)
    out = rasterize(scene, pose, K, Crop.full(32, 32))
    centre = (slice(15, 17), slice(15, 17))
    assert float(out.alpha[centre].min()) > 0.9     # pixel centres sit half a pixel off the Gaussian's
    torch.testing.assert_close(out.expected_depth[centre], torch.full((2, 2), 0.3))
    torch.testing.assert_close(out.depth[centre], 0.3 * out.alpha[centre])


def test_bad_pose_shape_is_a_clear_error():
    scene = random_scene(4)
    K, _ = camera(16)
    with pytest.raises(ValueError, match="4x4"):
        rasterize(scene, torch.eye(3), K, Crop.full(16, 16))
    with pytest.raises(ValueError, match="backend"):
        rasterize(scene, torch.eye(4), K, Crop.full(16, 16), backend="opengl")
