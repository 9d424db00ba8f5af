"""Differentiable Gaussian-splatting rasterizer in pure PyTorch (the CPU reference backend).

EWA splatting as in 3DGS: each Gaussian is projected to a 2D Gaussian (Jacobian of the pinhole
projection, +0.3 px² low-pass), sorted by camera depth once, and composited front to back per pixel:
colour = Σ c_i α_i T_i, depth = Σ z_i α_i T_i (the paper's depth), alpha = Σ α_i T_i, with
T_i = Π_{j<i} (1 - α_j). Only a crop window is rendered. Work is packed: one row per (tile, Gaussian)
pair that overlaps (no padding of tiles to a common length); the transmittance is a segmented
exclusive log-cumsum over each tile's depth-sorted rows. Gradients flow to every Gaussian parameter
and to the pose ``cam_from_obj`` (so a pypose se3 tangent composed into it gets a gradient).

Conventions: OpenCV camera (x right, y down, z forward), pixel (0, 0) centred at (0, 0), metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gtr.splat import kernel
from gtr.splat.gaussians import Gaussians, quat_to_matrix

ALPHA_MIN = 1.0 / 255.0   # contributions below this are skipped (as in 3DGS / gsplat)
ALPHA_MAX = 0.99
T_MIN = 1e-4              # compositing stops once the transmittance falls below this
LOW_PASS_PX2 = 0.3
SIGMA_EXTENT = 3.0


@dataclass(frozen=True)
class Crop:
    """A pixel rectangle [x0, x1) x [y0, y1) of the full image."""

    x0: int
    y0: int
    x1: int
    y1: int

    @property
    def width(self) -> int:
        return self.x1 - self.x0

    @property
    def height(self) -> int:
        return self.y1 - self.y0

    @staticmethod
    def full(width: int, height: int) -> "Crop":
        return Crop(0, 0, width, height)

    @staticmethod
    def around(mask, margin_px: int = 8) -> "Crop":
        """The bounding rectangle of a boolean mask [H, W] (numpy or torch), grown by ``margin_px``."""
        rows = mask.any(1).nonzero()
        cols = mask.any(0).nonzero()
        if len(rows) == 0:
            raise ValueError("Crop.around: the mask is empty")
        h, w = mask.shape
        return Crop(max(int(cols.min()) - margin_px, 0), max(int(rows.min()) - margin_px, 0),
                    min(int(cols.max()) + 1 + margin_px, w), min(int(rows.max()) + 1 + margin_px, h))


@dataclass
class Render:
    """A rendered crop: every image is [crop.height, crop.width(, 3)]."""

    rgb: torch.Tensor     # [h, w, 3] in [0, 1], composited over ``background``
    depth: torch.Tensor   # [h, w] metres, Σ z α T (not normalised by alpha)
    alpha: torch.Tensor   # [h, w] accumulated opacity in [0, 1]
    crop: Crop

    @property
    def expected_depth(self) -> torch.Tensor:
        """Depth normalised by the accumulated alpha (0 where nothing was drawn)."""
        return torch.where(self.alpha > 1e-3, self.depth / self.alpha.clamp_min(1e-3), torch.zeros_like(self.depth))


@dataclass
class Projected:
    """Per-Gaussian screen-space quantities of the Gaussians that survive culling, sorted near to far."""

    index: torch.Tensor    # [M] indices into the input Gaussians
    mean2d: torch.Tensor   # [M, 2] pixel coordinates (u, v)
    conic: torch.Tensor    # [M, 3] inverse 2D covariance (a, b, c): a dx² + 2 b dx dy + c dy²
    depth: torch.Tensor    # [M] camera z, metres
    radius: torch.Tensor   # [M] screen radius in pixels (3 sigma), no grad
    opacity: torch.Tensor  # [M]
    colour: torch.Tensor   # [M, 3]


def _check_inputs(cam_from_obj: torch.Tensor, K: torch.Tensor) -> None:
    if tuple(cam_from_obj.shape) != (4, 4):
        raise ValueError(f"cam_from_obj must be a 4x4 object-in-camera pose. Got {tuple(cam_from_obj.shape)}")
    if tuple(K.shape) != (3, 3):
        raise ValueError(f"K must be a 3x3 pinhole matrix. Got {tuple(K.shape)}")


def project_gaussians(gaussians: Gaussians, cam_from_obj: torch.Tensor, K: torch.Tensor, crop: Crop,
                      near_m: float = 0.05) -> Projected:
    """Project, cull (near plane, outside the crop, invisible) and depth-sort the Gaussians."""
    _check_inputs(cam_from_obj, K)
    rotation, translation = cam_from_obj[:3, :3], cam_from_obj[:3, 3]
    means_cam = gaussians.means @ rotation.T + translation                       # [N, 3]
    z = means_cam[:, 2]
    with torch.no_grad():
        keep = z > near_m
    idx = keep.nonzero().squeeze(1)
    means_cam, z = means_cam[idx], z[idx]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x, y = means_cam[:, 0], means_cam[:, 1]
    inv_z = 1.0 / z
    u = fx * x * inv_z + cx
    v = fy * y * inv_z + cy
    local = quat_to_matrix(gaussians.quats[idx]) * torch.exp(gaussians.log_scales[idx])[:, None, :]  # R S
    world = rotation @ local                                                     # [M, 3, 3] camera-frame R S
    zeros = torch.zeros_like(z)
    jac = torch.stack([torch.stack([fx * inv_z, zeros, -fx * x * inv_z * inv_z], -1),
                       torch.stack([zeros, fy * inv_z, -fy * y * inv_z * inv_z], -1)], 1)  # [M, 2, 3]
    half = jac @ world                                                           # [M, 2, 3]
    cov = half @ half.transpose(1, 2)                                            # [M, 2, 2]
    a = cov[:, 0, 0] + LOW_PASS_PX2
    b = cov[:, 0, 1]
    c = cov[:, 1, 1] + LOW_PASS_PX2
    det = (a * c - b * b).clamp_min(1e-12)
    conic = torch.stack([c / det, -b / det, a / det], -1)
    with torch.no_grad():
        mid = 0.5 * (a + c)
        lam = mid + torch.sqrt((mid * mid - det).clamp_min(0.1))
        radius = torch.ceil(SIGMA_EXTENT * torch.sqrt(lam))
        visible = ((u + radius >= crop.x0) & (u - radius <= crop.x1 - 1)
                   & (v + radius >= crop.y0) & (v - radius <= crop.y1 - 1))
        order = torch.argsort(z.masked_fill(~visible, float("inf")))[: int(visible.sum())]
    return Projected(index=idx[order], mean2d=torch.stack([u, v], -1)[order], conic=conic[order],
                     depth=z[order], radius=radius[order], opacity=gaussians.opacities[idx[order]],
                     colour=gaussians.colours[idx[order]])


def _tile_ranges(proj: Projected, crop: Crop, tile: int, tiles_x: int, tiles_y: int
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Inclusive tile ranges (tx0, tx1, ty0, ty1) [M] each Gaussian's 3-sigma box overlaps. No grad."""
    with torch.no_grad():
        u = proj.mean2d[:, 0] - crop.x0
        v = proj.mean2d[:, 1] - crop.y0
        r = proj.radius
        return (torch.floor((u - r) / tile).clamp(0, tiles_x - 1).long(),
                torch.floor((u + r) / tile).clamp(0, tiles_x - 1).long(),
                torch.floor((v - r) / tile).clamp(0, tiles_y - 1).long(),
                torch.floor((v + r) / tile).clamp(0, tiles_y - 1).long())


def _tile_pairs(proj: Projected, crop: Crop, tile: int, tiles_x: int, tiles_y: int
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """(tile id, Gaussian row) of every overlapping pair, sorted by tile then depth. No grad."""
    with torch.no_grad():
        tx0, tx1, ty0, ty1 = _tile_ranges(proj, crop, tile, tiles_x, tiles_y)
        span_x = tx1 - tx0 + 1
        counts = span_x * (ty1 - ty0 + 1)
        rows = torch.repeat_interleave(torch.arange(len(counts)), counts)
        starts = torch.cumsum(counts, 0) - counts
        k = torch.arange(len(rows)) - starts[rows]
        tile_x = tx0[rows] + k % span_x[rows]
        tile_y = ty0[rows] + torch.div(k, span_x[rows], rounding_mode="floor")
        tile_id = tile_y * tiles_x + tile_x
        order = torch.argsort(tile_id * len(counts) + rows)   # rows are already depth ranks
    return tile_id[order], rows[order]


def _segments(tile_id: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """For rows sorted by tile: the first and last row index of each row's tile."""
    n = len(tile_id)
    first = torch.ones(n, dtype=torch.bool)
    first[1:] = tile_id[1:] != tile_id[:-1]
    last = torch.ones(n, dtype=torch.bool)
    last[:-1] = first[1:]
    rows = torch.arange(n)
    start = torch.cummax(torch.where(first, rows, 0), 0).values
    end = torch.flip(torch.cummin(torch.flip(torch.where(last, rows, n - 1), [0]), 0).values, [0])
    return start, end


class _CompositePairs(torch.autograd.Function):
    """Front-to-back compositing of packed (tile, Gaussian) rows, with a hand-written backward.

    Rows are sorted by tile, then near to far. Each row covers the tile's pixels (``px``, ``py``:
    [P, tile²] pixel coordinates). Returns per tile and pixel Σ_i f_i α_i T_i for the 5 features
    (r, g, b, z, 1). The backward uses dL/dα_i = T_i (g·f_i) − (Σ_{k>i} w_k g·f_k) / (1 − α_i).
    """

    @staticmethod
    def forward(ctx, mean2d, conic, opacity, radius, features, px, py, tile_id, n_tiles):
        dx = px - mean2d[:, :1]
        dy = py - mean2d[:, 1:]
        power = -0.5 * (conic[:, :1] * dx * dx + conic[:, 2:] * dy * dy) - conic[:, 1:2] * dx * dy
        raw = opacity[:, None] * torch.exp(power.clamp_max(0.0))
        inside = (dx.abs() <= radius[:, None]) & (dy.abs() <= radius[:, None])
        active = (raw >= ALPHA_MIN) & inside & (power <= 0.0)
        alpha = torch.where(active, raw.clamp_max(ALPHA_MAX), torch.zeros_like(raw))
        log_t = torch.log1p(-alpha).double()
        exclusive = torch.cumsum(log_t, 0) - log_t
        start, end = _segments(tile_id)
        transmittance = torch.exp(exclusive - exclusive[start]).to(alpha.dtype)
        weight = torch.where(transmittance > T_MIN, alpha * transmittance, torch.zeros_like(alpha))
        out = torch.zeros(n_tiles, px.shape[1], features.shape[1], dtype=features.dtype)
        out.index_add_(0, tile_id, weight[:, :, None] * features[:, None, :])
        ctx.save_for_backward(mean2d, conic, opacity, features, dx, dy, alpha, transmittance, weight,
                              tile_id, start, end, active & (raw < ALPHA_MAX))
        return out

    @staticmethod
    def backward(ctx, grad_out):
        (mean2d, conic, opacity, features, dx, dy, alpha, transmittance, weight,
         tile_id, start, end, differentiable) = ctx.saved_tensors
        g = grad_out[tile_id]                                                  # [P, T², 5]
        g_dot_f = torch.einsum("ptf,pf->pt", g, features)
        grad_features = torch.einsum("pt,ptf->pf", weight, g)
        contribution = (weight * g_dot_f).double()
        inclusive = torch.cumsum(contribution, 0)
        behind = (inclusive[end] - inclusive).to(alpha.dtype)                 # Σ_{k>i} w_k g·f_k
        grad_alpha = torch.where(transmittance > T_MIN, transmittance * g_dot_f, torch.zeros_like(alpha))
        grad_alpha = grad_alpha - behind / (1.0 - alpha)
        grad_power = torch.where(differentiable, grad_alpha * alpha, torch.zeros_like(alpha))
        a, b, c = conic[:, :1], conic[:, 1:2], conic[:, 2:]
        grad_u = (grad_power * (a * dx + b * dy)).sum(1)
        grad_v = (grad_power * (b * dx + c * dy)).sum(1)
        grad_conic = torch.stack([(grad_power * dx * dx).sum(1) * -0.5, -(grad_power * dx * dy).sum(1),
                                  (grad_power * dy * dy).sum(1) * -0.5], 1)
        grad_opacity = grad_power.sum(1) / opacity.clamp_min(1e-12)
        return (torch.stack([grad_u, grad_v], 1), grad_conic, grad_opacity, None, grad_features,
                None, None, None, None)


def rasterize(gaussians: Gaussians, cam_from_obj: torch.Tensor, K: torch.Tensor, crop: Crop,
              background: torch.Tensor | None = None, tile: int = 8, near_m: float = 0.05,
              backend: str = "auto") -> Render:
    """Render colour, depth and alpha of the crop window. Differentiable in the Gaussians and the pose.

    cam_from_obj: [4, 4] object-in-camera pose. K: [3, 3] intrinsics of the full image. background: [3].
    backend: "kernel" (compiled C compositing, float32), "torch" (the pure-PyTorch reference) or "auto"
    (the kernel when it could be built and the Gaussians are float32).
    """
    if backend not in ("auto", "kernel", "torch"):
        raise ValueError(f"backend must be auto, kernel or torch. Got {backend!r}")
    dtype = gaussians.means.dtype
    use_kernel = backend == "kernel" or (backend == "auto" and dtype == torch.float32 and kernel.available())
    if use_kernel and not kernel.available():
        raise RuntimeError("the compiled compositing kernel is unavailable (no C compiler?); use backend='torch'")
    K = K.to(dtype)
    proj = project_gaussians(gaussians, cam_from_obj.to(dtype), K, crop, near_m)
    tiles_x = -(-crop.width // tile)
    tiles_y = -(-crop.height // tile)
    n_tiles = tiles_x * tiles_y
    features = torch.cat([proj.colour, proj.depth[:, None], torch.ones_like(proj.depth)[:, None]], 1)  # [M, 5]
    if len(proj.depth) == 0:
        image = torch.zeros(crop.height, crop.width, 5, dtype=dtype)
    elif use_kernel:
        tile_start, rows = kernel.build_pairs(*_tile_ranges(proj, crop, tile, tiles_x, tiles_y), tiles_x, n_tiles)
        layout = (tiles_x, tiles_y, tile, crop.x0, crop.y0, crop.width, crop.height)
        image = kernel.CompositeKernel.apply(proj.mean2d, proj.conic, proj.opacity, proj.radius, features,
                                             rows, tile_start, layout).to(dtype)
    else:
        tile_id, rows = _tile_pairs(proj, crop, tile, tiles_x, tiles_y)
        with torch.no_grad():
            local_v, local_u = torch.meshgrid(torch.arange(tile), torch.arange(tile), indexing="ij")
            origin_u = (tile_id % tiles_x) * tile + crop.x0
            origin_v = torch.div(tile_id, tiles_x, rounding_mode="floor") * tile + crop.y0
            px = (origin_u[:, None] + local_u.reshape(1, -1)).to(dtype)            # [P, tile²]
            py = (origin_v[:, None] + local_v.reshape(1, -1)).to(dtype)
        out = _CompositePairs.apply(proj.mean2d[rows], proj.conic[rows], proj.opacity[rows],
                                    proj.radius[rows], features[rows], px, py, tile_id, n_tiles)
        image = out.reshape(tiles_y, tiles_x, tile, tile, 5).permute(0, 2, 1, 3, 4)
        image = image.reshape(tiles_y * tile, tiles_x * tile, 5)[: crop.height, : crop.width]
    return _finish(image, crop, background)


def _finish(image: torch.Tensor, crop: Crop, background: torch.Tensor | None) -> Render:
    alpha = image[..., 4]
    rgb = image[..., :3]
    if background is not None:
        rgb = rgb + (1.0 - alpha)[..., None] * background.to(image.dtype)
    return Render(rgb=rgb, depth=image[..., 3], alpha=alpha, crop=crop)


def rasterize_dense(gaussians: Gaussians, cam_from_obj: torch.Tensor, K: torch.Tensor, crop: Crop,
                    background: torch.Tensor | None = None, near_m: float = 0.05) -> Render:
    """The naive reference: every pixel against every visible Gaussian ([pixels, M] tensors).

    Same maths as :func:`rasterize` without tiles; used in tests and as the benchmark's ratio baseline.
    """
    dtype = gaussians.means.dtype
    K = K.to(dtype)
    proj = project_gaussians(gaussians, cam_from_obj.to(dtype), K, crop, near_m)
    py, px = torch.meshgrid(torch.arange(crop.y0, crop.y1, dtype=dtype), torch.arange(crop.x0, crop.x1, dtype=dtype),
                            indexing="ij")
    px, py = px.reshape(-1, 1), py.reshape(-1, 1)
    dx = px - proj.mean2d[None, :, 0]
    dy = py - proj.mean2d[None, :, 1]
    power = (-0.5 * (proj.conic[None, :, 0] * dx * dx + proj.conic[None, :, 2] * dy * dy)
             - proj.conic[None, :, 1] * dx * dy)
    alpha = (proj.opacity[None] * torch.exp(power.clamp_max(0.0))).clamp_max(ALPHA_MAX)
    inside = (dx.abs() <= proj.radius[None]) & (dy.abs() <= proj.radius[None])
    alpha = torch.where((alpha >= ALPHA_MIN) & inside, alpha, torch.zeros_like(alpha))
    log_t = torch.log1p(-alpha).double()
    transmittance = torch.exp(torch.cumsum(log_t, 1) - log_t).to(dtype)
    weight = torch.where(transmittance > T_MIN, alpha * transmittance, torch.zeros_like(alpha))
    features = torch.cat([proj.colour, proj.depth[:, None], torch.ones_like(proj.depth)[:, None]], 1)
    return _finish((weight @ features).reshape(crop.height, crop.width, 5), crop, background)
