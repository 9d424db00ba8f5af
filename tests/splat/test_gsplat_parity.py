"""gsplat (CUDA) and the torch reference render the same small scene (skipped without CUDA)."""

from __future__ import annotations

import pytest
import torch

from gtr.splat.rasterize import Crop, rasterize
from gtr.splat.render import gsplat_available, render
from tests.splat.conftest import camera, random_scene

pytestmark = pytest.mark.skipif(not gsplat_available(), reason="gsplat parity needs CUDA and gsplat")


def test_gsplat_matches_torch_forward_and_gradients():
    scene = random_scene(300)
    K, pose = camera(64)
    crop = Crop(4, 2, 60, 58)
    leaves = [scene.means, scene.log_scales, scene.opacity_logits, scene.sh_dc]
    outs = []
    for backend in ("torch", "gsplat"):
        for t in leaves:
            t.grad = None
            t.requires_grad_(True)
        out = render(scene, pose, K, crop, backend=backend)
        g = torch.Generator().manual_seed(0)
        loss = (out.rgb * torch.randn(out.rgb.shape, generator=g)).sum() + out.alpha.sum()
        grads = torch.autograd.grad(loss, leaves)
        outs.append((out, grads))
    (a, ga), (b, gb) = outs
    torch.testing.assert_close(b.rgb, a.rgb, atol=2e-3, rtol=1e-2)
    torch.testing.assert_close(b.alpha, a.alpha, atol=2e-3, rtol=1e-2)
    torch.testing.assert_close(b.depth, a.depth, atol=2e-4, rtol=1e-2)
    for x, y in zip(gb, ga):
        torch.testing.assert_close(x, y, atol=1e-2 * float(y.abs().max()), rtol=5e-2)
    assert rasterize  # the reference is the CPU path
