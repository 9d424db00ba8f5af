"""A pool of per-keyframe Gaussian models for render-and-compare refinement in the online tracker.

Each keyframe gets Gaussians initialised from its RGB-D at its final pose and briefly fitted on its own
view. A new keyframe's pose is refined against the frozen Gaussians of the earlier keyframes closest
to it in orientation (README "How the tracker works": refine=gs, or refine=auto when the geometric complexity is low).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gtr.geometry import geodesic_deg
from gtr.splat.fit import FitConfig, View, fit_gaussians
from gtr.splat.gaussians import Gaussians, init_from_rgbd
from gtr.splat.pose import PoseRefineConfig, PoseRefinement, refine_pose

REFINE_MODES = ("icp", "auto", "gs")


@dataclass
class SplatRefineConfig:
    """When and how the tracker refines keyframes by 3DGS render-and-compare."""

    mode: str = "icp"                        # icp: never; gs: every keyframe; auto: low geometric complexity
    complexity_threshold: float = 0.008      # auto: mean λ1/(λ1+λ2+λ3) below this means "smooth"
    stride_px: int = 2                       # one Gaussian per stride² masked pixels
    fit_iterations: int = 20                 # Adam steps on a new keyframe's own view
    fit_downscale: int = 1
    neighbours: int = 1                      # earlier keyframes (nearest in orientation) in the frozen model
    max_correction_deg: float = 3.0          # a larger change than these is rejected
    max_correction_m: float = 0.01
    render: str = "torch"                    # torch | gsplat
    pose: PoseRefineConfig = field(default_factory=lambda: PoseRefineConfig(levels=(1,), iterations=(40,)))

    def __post_init__(self) -> None:
        if self.mode not in REFINE_MODES:
            raise ValueError(f"refine mode must be one of {REFINE_MODES}. Got {self.mode!r}")
        if isinstance(self.pose, dict):
            self.pose = PoseRefineConfig(**self.pose)
        self.pose.render = self.render

    def applies(self, geometric_complexity: float) -> bool:
        if self.mode == "gs":
            return True
        return self.mode == "auto" and bool(np.isfinite(geometric_complexity)) \
            and geometric_complexity < self.complexity_threshold


@dataclass
class _Entry:
    index: int
    ob_in_cam: np.ndarray
    gaussians: Gaussians


class KeyframeSplats:
    """Per-keyframe Gaussians (object frame) and refinement of new keyframes against them."""

    def __init__(self, K: np.ndarray, config: SplatRefineConfig | None = None):
        self.K = np.asarray(K, np.float64)
        self.config = config or SplatRefineConfig()
        self.entries: list[_Entry] = []

    def __len__(self) -> int:
        return len(self.entries)

    def add(self, index: int, rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, ob_in_cam: np.ndarray) -> None:
        """Initialise and briefly fit the Gaussians of one keyframe at its (final) pose."""
        cfg = self.config
        initial = init_from_rgbd(rgb, depth_m, mask, self.K, ob_in_cam, stride_px=cfg.stride_px)
        if len(initial) == 0:
            return
        if cfg.fit_iterations > 0:
            view = View.from_numpy(rgb, depth_m, mask, self.K, ob_in_cam).downscaled(cfg.fit_downscale)
            fitted = fit_gaussians(initial, [view], FitConfig(iterations=cfg.fit_iterations, prune_every=0,
                                                               render=cfg.render)).gaussians
        else:
            fitted = initial
        self.entries.append(_Entry(index, np.asarray(ob_in_cam, np.float64).copy(), fitted))

    def model_near(self, ob_in_cam: np.ndarray) -> Gaussians | None:
        """The Gaussians of the ``neighbours`` keyframes closest in orientation to ``ob_in_cam``."""
        if not self.entries:
            return None
        order = sorted(self.entries, key=lambda e: geodesic_deg(e.ob_in_cam[:3, :3], ob_in_cam[:3, :3]))
        return Gaussians.concat([e.gaussians for e in order[: self.config.neighbours]])

    def refine(self, rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, ob_in_cam: np.ndarray
               ) -> tuple[np.ndarray, PoseRefinement | None, bool]:
        """(pose, refinement, accepted) of a new keyframe starting from ``ob_in_cam`` (its ICP estimate)."""
        model = self.model_near(ob_in_cam)
        if model is None or not np.asarray(mask, bool).any():
            return ob_in_cam, None, False
        view = View.from_numpy(rgb, depth_m, mask, self.K, ob_in_cam)
        result = refine_pose(model, view, ob_in_cam, self.config.pose)
        if result.pixels == 0 or not np.isfinite(result.loss) or result.loss >= result.initial_loss:
            return ob_in_cam, result, False
        change_deg = geodesic_deg(result.ob_in_cam[:3, :3], ob_in_cam[:3, :3])
        change_m = float(np.linalg.norm(result.ob_in_cam[:3, 3] - ob_in_cam[:3, 3]))
        if change_deg > self.config.max_correction_deg or change_m > self.config.max_correction_m:
            return ob_in_cam, result, False
        return result.ob_in_cam, result, True
