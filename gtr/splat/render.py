"""One rendering entry point over two backends with the same names and conventions (README "Gaussian splatting on the CPU").

``torch``: the CPU reference in :mod:`gtr.splat.rasterize` (with the compiled compositing kernel when it
builds). ``gsplat``: gsplat's CUDA rasterizer, loaded lazily, only where CUDA exists. Both return a
:class:`Render` of the crop: colour, depth Σ z α T, alpha.
"""

from __future__ import annotations

import torch

from gtr.splat.gaussians import Gaussians
from gtr.splat.rasterize import Crop, Render, rasterize

BACKENDS = ("torch", "gsplat")


def gsplat_available() -> bool:
    """True when CUDA is present and gsplat imports."""
    if not torch.cuda.is_available():
        return False
    try:
        import gsplat  # noqa: F401
    except ImportError:
        return False
    return True


def render(gaussians: Gaussians, cam_from_obj: torch.Tensor, K: torch.Tensor, crop: Crop,
           backend: str = "torch", background: torch.Tensor | None = None) -> Render:
    """Render the crop with the named backend; outputs are on the Gaussians' device and dtype."""
    if backend == "torch":
        return rasterize(gaussians, cam_from_obj, K, crop, background)
    if backend == "gsplat":
        return rasterize_gsplat(gaussians, cam_from_obj, K, crop, background)
    raise ValueError(f"render backend must be one of {', '.join(BACKENDS)}. Got {backend!r}")


def rasterize_gsplat(gaussians: Gaussians, cam_from_obj: torch.Tensor, K: torch.Tensor, crop: Crop,
                     background: torch.Tensor | None = None) -> Render:
    """gsplat's rasterizer on the crop (its principal point shifted by the crop origin). Needs CUDA."""
    if not gsplat_available():
        raise RuntimeError("render=gsplat needs CUDA and the gsplat package; use render=torch on this machine")
    from gsplat import rasterization

    device = torch.device("cuda")
    dtype = gaussians.means.dtype
    g = gaussians.map(lambda t: t.to(device, torch.float32))
    K_crop = K.to(device, torch.float32).clone()
    K_crop[0, 2] -= crop.x0
    K_crop[1, 2] -= crop.y0
    colours, alphas, _ = rasterization(
        means=g.means, quats=g.quats, scales=torch.exp(g.log_scales), opacities=torch.sigmoid(g.opacity_logits),
        colors=g.colours, viewmats=cam_from_obj.to(device, torch.float32)[None], Ks=K_crop[None],
        width=crop.width, height=crop.height, near_plane=0.05, render_mode="RGB+D", packed=False,
        rasterize_mode="classic")
    image = colours[0].to(gaussians.means.device, dtype)
    alpha = alphas[0, ..., 0].to(gaussians.means.device, dtype)
    rgb = image[..., :3]
    if background is not None:
        rgb = rgb + (1.0 - alpha)[..., None] * background.to(rgb)
    return Render(rgb=rgb, depth=image[..., 3], alpha=alpha, crop=crop)
