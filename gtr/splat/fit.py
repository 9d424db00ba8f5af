"""Fitting Gaussians to posed RGB-D views: Adam on the paper's colour + depth loss, opacity pruning.

L = λc ((1 − λ) L1 + λ (1 − SSIM)) + λd L1(depth) + λa L1(alpha, mask) + λr reg, λ = 0.2, over the
object's crop; colour and depth terms inside the mask, the alpha term everywhere in the crop (so nothing
is drawn off the object). SSIM is kornia's. reg penalises Gaussians larger than ``max_scale_m``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import kornia
import numpy as np
import torch

from gtr.splat.gaussians import Gaussians
from gtr.splat.rasterize import Crop, Render
from gtr.splat.render import render as render_view


@dataclass
class View:
    """One posed RGB-D observation of the object, as tensors."""

    rgb: torch.Tensor        # [H, W, 3] float32 in [0, 1]
    depth: torch.Tensor      # [H, W] float32 metres, 0 = missing
    mask: torch.Tensor       # [H, W] bool object pixels
    K: torch.Tensor          # [3, 3]
    ob_in_cam: torch.Tensor  # [4, 4] object-in-camera pose
    crop: Crop

    @staticmethod
    def from_numpy(rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, K: np.ndarray, ob_in_cam: np.ndarray,
                   margin_px: int = 8) -> "View":
        """From uint8 RGB [H, W, 3], depth [H, W] (metres), a boolean mask and a 4x4 pose."""
        mask_t = torch.as_tensor(np.asarray(mask, bool))
        return View(rgb=torch.as_tensor(rgb, dtype=torch.float32) / 255.0,
                    depth=torch.as_tensor(np.nan_to_num(depth_m), dtype=torch.float32), mask=mask_t,
                    K=torch.as_tensor(K, dtype=torch.float32),
                    ob_in_cam=torch.as_tensor(ob_in_cam, dtype=torch.float32),
                    crop=Crop.around(mask_t, margin_px))

    def downscaled(self, factor: int) -> "View":
        """The view at 1/factor resolution (area-averaged colour, nearest depth and mask, K rescaled)."""
        if factor == 1:
            return self
        h, w = self.mask.shape
        size = (max(w // factor, 1), max(h // factor, 1))
        rgb = cv2.resize(self.rgb.numpy(), size, interpolation=cv2.INTER_AREA)
        depth = cv2.resize(self.depth.numpy(), size, interpolation=cv2.INTER_NEAREST)
        mask = cv2.resize(self.mask.numpy().astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0.5
        K = self.K.clone()
        K[:2, :2] /= factor
        K[:2, 2] = (K[:2, 2] + 0.5) / factor - 0.5
        mask_t = torch.from_numpy(mask)
        crop = Crop.around(mask_t, max(2, 8 // factor)) if mask.any() else Crop.full(*size)
        return View(torch.from_numpy(rgb), torch.from_numpy(depth), mask_t, K, self.ob_in_cam, crop)

    def cropped(self, image: torch.Tensor) -> torch.Tensor:
        c = self.crop
        return image[c.y0:c.y1, c.x0:c.x1]


@dataclass
class FitConfig:
    iterations: int = 200
    lambda_ssim: float = 0.2          # λ: the SSIM share of the colour term
    lambda_colour: float = 1.0        # λc
    lambda_depth: float = 20.0        # λd, per metre (20 → a 5 cm depth error costs as much as L1 colour 1.0)
    lambda_alpha: float = 0.5         # silhouette term
    lambda_reg: float = 10.0          # λr, per metre of excess scale
    max_scale_m: float = 0.01
    lr_means_m: float = 1e-4
    lr_log_scales: float = 5e-3
    lr_quats: float = 1e-3
    lr_opacity: float = 5e-2
    lr_colour: float = 5e-3
    prune_opacity: float = 0.01       # Gaussians below this opacity are removed ...
    prune_every: int = 100            # ... every this many iterations
    seed: int = 0
    render: str = "torch"             # rasterizer backend: torch | gsplat


@dataclass
class FitResult:
    gaussians: Gaussians
    losses: list[float] = field(default_factory=list)
    pruned: int = 0


def ssim_map(a: torch.Tensor, b: torch.Tensor, window: int = 11) -> torch.Tensor:
    """Per-pixel SSIM [h, w] of two [h, w, C] images in [0, 1] (mean over channels)."""
    return kornia.metrics.ssim(a.permute(2, 0, 1)[None], b.permute(2, 0, 1)[None], window).mean(1)[0]


def view_loss(render: Render, view: View, config: FitConfig) -> torch.Tensor:
    """The fitting loss of one rendered crop against its view (a scalar)."""
    rgb = view.cropped(view.rgb)
    depth = view.cropped(view.depth)
    mask = view.cropped(view.mask)
    inside = mask.float()
    n_inside = inside.sum().clamp_min(1.0)
    l1 = ((render.rgb - rgb).abs().mean(-1) * inside).sum() / n_inside
    ssim = (ssim_map(render.rgb.clamp(0, 1), rgb) * inside).sum() / n_inside
    valid_depth = inside * (depth > 0).float()
    depth_l1 = ((render.depth - depth).abs() * valid_depth).sum() / valid_depth.sum().clamp_min(1.0)
    alpha_l1 = (render.alpha - inside).abs().mean()
    colour = (1 - config.lambda_ssim) * l1 + config.lambda_ssim * (1 - ssim)
    return config.lambda_colour * colour + config.lambda_depth * depth_l1 + config.lambda_alpha * alpha_l1


def _scale_regulariser(gaussians: Gaussians, config: FitConfig) -> torch.Tensor:
    excess = (torch.exp(gaussians.log_scales).max(1).values - config.max_scale_m).clamp_min(0.0)
    return excess.mean() if len(gaussians) else torch.zeros(())


def _optimiser(params: dict[str, torch.Tensor], config: FitConfig) -> torch.optim.Adam:
    rates = {"means": config.lr_means_m, "log_scales": config.lr_log_scales, "quats": config.lr_quats,
             "opacity_logits": config.lr_opacity, "sh_dc": config.lr_colour}
    return torch.optim.Adam([{"params": [params[name]], "lr": lr} for name, lr in rates.items()], eps=1e-15)


def fit_gaussians(gaussians: Gaussians, views: list[View], config: FitConfig | None = None,
                  progress: bool = False) -> FitResult:
    """Optimise ``gaussians`` (object frame) so they re-render every view at its pose; poses stay fixed.

    One view per Adam step, cycling in a seeded random order. Returns the fitted (detached) Gaussians.
    """
    config = config or FitConfig()
    if not views:
        raise ValueError("fit_gaussians needs at least one view")
    rng = np.random.default_rng(config.seed)
    params = {name: t.detach().clone().requires_grad_(name != "sh_rest")
              for name, t in gaussians.tensors().items()}
    optimiser = _optimiser(params, config)
    result = FitResult(gaussians)
    order: list[int] = []
    steps = range(config.iterations)
    if progress:
        from tqdm import tqdm
        steps = tqdm(steps, desc="fit 3DGS", unit="it", leave=False)
    for step in steps:
        if not order:
            order = list(rng.permutation(len(views)))
        view = views[order.pop()]
        current = Gaussians(**params)
        render = render_view(current, view.ob_in_cam, view.K, view.crop, config.render)
        loss = view_loss(render, view, config) + config.lambda_reg * _scale_regulariser(current, config)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        result.losses.append(float(loss.detach()))
        if config.prune_every and (step + 1) % config.prune_every == 0 and step + 1 < config.iterations:
            keep = torch.sigmoid(params["opacity_logits"].detach()) >= config.prune_opacity
            if not bool(keep.all()):
                result.pruned += int((~keep).sum())
                params = {name: t.detach()[keep].clone().requires_grad_(name != "sh_rest")
                          for name, t in params.items()}
                optimiser = _optimiser(params, config)
    fitted = Gaussians(**{name: t.detach() for name, t in params.items()})
    fitted.quats.div_(torch.linalg.norm(fitted.quats, dim=1, keepdim=True).clamp_min(1e-12))
    result.gaussians = fitted
    return result


def masked_psnr(render: Render, view: View) -> float:
    """PSNR (dB) of the rendered colour against the view over the mask's pixels (colours in [0, 1])."""
    mask = view.cropped(view.mask)
    err = ((render.rgb.detach().clamp(0, 1) - view.cropped(view.rgb)) ** 2).mean(-1)[mask]
    mse = float(err.mean()) if err.numel() else float("nan")
    return float(10.0 * np.log10(1.0 / max(mse, 1e-12)))
