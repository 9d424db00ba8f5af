"""Render-and-compare pose refinement against a frozen Gaussian model (README "How the tracker works").

The pose is T = T0 · Exp(ξ) with ξ = [ω, v] the ``gtr.lie`` tangent (rotation in radians about the object
origin, translation in metres along the object axes), so rotation and translation do not trade off through the
camera's lever arm. Adam, coarse to fine over an image pyramid, minimises

    L = λc L1(N_S(Î), N_S(I)) + λd L1(D̂ / α̂, D) + λa L1(α̂, M)

colour and depth over the compared support S: the pixels that both the observation's mask M and the
rendered model cover (α̂ ≥ ``min_coverage``); the silhouette over the crop. D̂ = Σ z α T is the depth the
model was fitted to, compared as the expected depth D̂ / α̂. N_S is a local normalisation of the grey image
((I − μ) / σ over a Gaussian window of σ = ``normalise_sigma_px``), with μ and σ taken over S only, the
same for both images: baked-in shading of earlier keyframes is smooth, so it does not drag the pose toward
the light (README "How the tracker works", step 5), and neither the background nor the edge of the model's coverage enters the window.
(Normalising over the whole crop put an artificial edge wherever a partial model's coverage ends; with the
unnormalised depth and the silhouette term, those pulled a partial model toward covering more of the
frame: 1.6° of spin bias on the noise-free can at a 12° view gap, ``benchmarks/bench_gs_bias.py``.)
The SSIM term of the fitting loss is left out because its structure part is the same local normalisation.
Early stopping: a level ends after ``patience`` steps without improvement; the best pose seen is kept.
(A forward-difference Gauss–Newton on the same residuals was tried: it converged to 0.4–1.7° where
Adam on the L1 loss reaches 0.1–0.2°, because the L2 model of the texture residual is poor.)
"""

from __future__ import annotations

from dataclasses import dataclass

import kornia
import numpy as np
import torch

from gtr.lie import se3_exp_torch
from gtr.splat.fit import View
from gtr.splat.gaussians import Gaussians
from gtr.splat.rasterize import Render
from gtr.splat.render import render as render_view


@dataclass
class PoseRefineConfig:
    levels: tuple[int, ...] = (2, 1)       # image pyramid, coarse to fine (downscale factors)
    iterations: tuple[int, ...] = (40, 40)  # Adam steps at most, per level
    lr_rotation_rad: float = 2e-3          # Adam step sizes (per level, times the downscale factor)
    lr_translation_m: float = 4e-4
    lr_decay: float = 0.96                 # per step
    lambda_colour: float = 1.0
    lambda_depth: float = 50.0             # per metre
    lambda_alpha: float = 0.0              # silhouette: rendered coverage against the observed mask (biased
                                           # for a partial model, which it pulls toward covering the frame)
    normalise_sigma_px: float = 3.0
    min_coverage: float = 0.9              # rendered alpha needed for a pixel to be compared
    patience: int = 8                      # steps without improvement that end a level
    min_improvement: float = 1e-4          # relative
    render: str = "torch"                   # rasterizer backend: torch | gsplat

    def __post_init__(self) -> None:
        self.levels, self.iterations = tuple(self.levels), tuple(self.iterations)
        if len(self.levels) != len(self.iterations) or not self.levels:
            raise ValueError(f"levels and iterations must be equally long and non-empty. Got {self.levels}, "
                             f"{self.iterations}")


@dataclass
class PoseRefinement:
    ob_in_cam: np.ndarray    # refined 4x4 object-in-camera pose
    loss: float              # loss at the returned pose
    initial_loss: float
    iterations: int
    converged: bool          # stopped early (no improvement) rather than at the iteration cap
    pixels: int              # compared pixels at the start


def normalised_grey(rgb: torch.Tensor, sigma_px: float, support: torch.Tensor | None = None) -> torch.Tensor:
    """Locally normalised grey image [h, w] of an [h, w, 3] image: (I − μ) / (σ + ε), with the local mean
    and deviation over a Gaussian window of σ = ``sigma_px`` taken over the pixels of ``support`` ([h, w]
    bool or weights; None: all pixels)."""
    grey = rgb.mean(-1)[None, None]
    size = 2 * int(np.ceil(3 * sigma_px)) + 1

    def blur(image: torch.Tensor) -> torch.Tensor:
        return kornia.filters.gaussian_blur2d(image, (size, size), (sigma_px, sigma_px),
                                              border_type="replicate" if support is None else "constant")

    if support is None:
        mean = blur(grey)
        centred = grey - mean
        variance = blur(centred * centred)
    else:
        weight = support.to(grey.dtype)[None, None]
        total = blur(weight).clamp_min(1e-6)
        mean = blur(grey * weight) / total
        centred = grey - mean
        variance = blur(centred * centred * weight) / total
    return (centred / (torch.sqrt(variance + 1e-6) + 0.01))[0, 0]


def _pose(base: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
    return base @ se3_exp_torch(xi)


class _Problem:
    """The render-and-compare loss of one view at a pose."""

    def __init__(self, model: Gaussians, view: View, config: PoseRefineConfig):
        self.model, self.view, self.config = model, view, config
        self.mask = view.cropped(view.mask)
        self.depth = view.cropped(view.depth)
        self.observed_rgb = view.cropped(view.rgb)

    def render(self, pose: torch.Tensor) -> Render:
        return render_view(self.model, pose, self.view.K, self.view.crop, self.config.render)

    def compared(self, render: Render) -> torch.Tensor:
        return self.mask & (render.alpha.detach() >= self.config.min_coverage)

    def loss(self, render: Render) -> torch.Tensor:
        cfg = self.config
        compared = self.compared(render)
        n = compared.sum().clamp_min(1)
        grey = normalised_grey(render.rgb, cfg.normalise_sigma_px, compared)
        target = normalised_grey(self.observed_rgb, cfg.normalise_sigma_px, compared)
        colour = ((grey - target).abs() * compared).sum() / n
        with_depth = compared & (self.depth > 0)
        depth = ((render.expected_depth - self.depth).abs() * with_depth).sum() / with_depth.sum().clamp_min(1)
        alpha = (render.alpha - self.mask.float()).abs().mean()
        return cfg.lambda_colour * colour + cfg.lambda_depth * depth + cfg.lambda_alpha * alpha

    def evaluate(self, ob_in_cam: np.ndarray) -> tuple[float, int]:
        """(loss, compared pixels) at a 4x4 pose, without gradients."""
        with torch.no_grad():
            rendered = self.render(torch.as_tensor(ob_in_cam, dtype=torch.float32))
            return float(self.loss(rendered)), int(self.compared(rendered).sum())


def pose_loss(model: Gaussians, view: View, ob_in_cam: np.ndarray, config: PoseRefineConfig | None = None,
              level: int | None = None) -> float:
    """The render-and-compare loss of ``view`` at ``ob_in_cam`` (no gradients), at downscale ``level``
    (default: the finest level of ``config.levels``); nan when the model covers none of the mask."""
    config = config or PoseRefineConfig()
    problem = _Problem(model.detach(), view.downscaled(config.levels[-1] if level is None else level), config)
    loss, pixels = problem.evaluate(ob_in_cam)
    return loss if pixels else float("nan")


def refine_pose(model: Gaussians, view: View, init_ob_in_cam: np.ndarray,
                config: PoseRefineConfig | None = None) -> PoseRefinement:
    """Refine the object-in-camera pose of ``view`` against the frozen ``model`` (object frame).

    ``view.ob_in_cam`` is ignored; the search starts at ``init_ob_in_cam``. Returns the best pose of the
    finest level, its loss and the loss at the start (both at the finest level).
    """
    config = config or PoseRefineConfig()
    frozen = model.detach()
    pose = torch.as_tensor(init_ob_in_cam, dtype=torch.float32)
    total, result = 0, None
    for factor, iterations in zip(config.levels, config.iterations):
        result = _refine_level(_Problem(frozen, view.downscaled(factor), config), pose, iterations, factor)
        pose, total = torch.as_tensor(result.ob_in_cam, dtype=torch.float32), total + result.iterations
    assert result is not None
    if len(config.levels) > 1 and result.pixels > 0:
        # The coarse levels may have moved the start: judge the result against the true start, finest level.
        start_loss, _ = _Problem(frozen, view.downscaled(config.levels[-1]), config).evaluate(init_ob_in_cam)
        if start_loss <= result.loss:
            return PoseRefinement(np.asarray(init_ob_in_cam, np.float64), start_loss, start_loss, total, False,
                                  result.pixels)
        return PoseRefinement(result.ob_in_cam, result.loss, start_loss, total, result.converged, result.pixels)
    return PoseRefinement(result.ob_in_cam, result.loss, result.initial_loss, total, result.converged,
                          result.pixels)


def _refine_level(problem: _Problem, base: torch.Tensor, iterations: int, factor: int) -> PoseRefinement:
    """Adam on ξ at one pyramid level; returns the best pose seen."""
    cfg = problem.config
    with torch.no_grad():
        pixels = int(problem.compared(problem.render(base)).sum())
    if pixels == 0:
        return PoseRefinement(base.double().numpy(), float("nan"), float("nan"), 0, False, 0)
    scale = factor * torch.tensor([cfg.lr_rotation_rad] * 3 + [cfg.lr_translation_m] * 3)
    xi = torch.zeros(6, requires_grad=True)
    optimiser = torch.optim.Adam([xi], lr=1.0)
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimiser, cfg.lr_decay)
    best_loss, best_xi, initial_loss, stale, converged, step = float("inf"), torch.zeros(6), float("nan"), 0, False, 0
    for step in range(1, iterations + 1):
        loss = problem.loss(problem.render(_pose(base, xi * scale)))
        value = float(loss.detach())
        if step == 1:
            initial_loss = value
        if value < best_loss * (1 - cfg.min_improvement):
            best_loss, best_xi, stale = value, xi.detach().clone(), 0
        else:
            stale += 1
            if stale >= cfg.patience:
                converged = True
                break
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        scheduler.step()
    refined = _pose(base, best_xi * scale).detach().double().numpy()
    refined[3] = [0.0, 0.0, 0.0, 1.0]
    u, _, vt = np.linalg.svd(refined[:3, :3])
    refined[:3, :3] = u @ vt
    return PoseRefinement(refined, best_loss, initial_loss, step, converged, pixels)
