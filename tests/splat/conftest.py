"""A short textured synthetic sequence and a model fitted on its first frame (seeded, per session)."""

from __future__ import annotations

import pytest
import torch

from gtr.io.sequence import open_sequence
from gtr.splat.fit import FitConfig, View, fit_gaussians
from gtr.splat.gaussians import SH_REST, Gaussians, init_from_rgbd
from gtr.synth.generate import SynthSpec, generate_sequence
from gtr.synth.trajectory import TurntableTrajectory


@pytest.fixture(scope="session")
def splat_sequence(tmp_path_factory):
    spec = SynthSpec(object="box", frames=8, width=320, height=240,
                     trajectory=TurntableTrajectory(turn_deg=60.0, tilt_deg=20.0))
    return open_sequence(generate_sequence(spec, tmp_path_factory.mktemp("splat") / "box", progress=False))


def view_of(seq, index: int) -> View:
    return View.from_numpy(seq.rgb(index), seq.depth_m(index), seq.mask(index), seq.K, seq.gt_pose(index))


@pytest.fixture(scope="session")
def first_frame_fit(splat_sequence):
    """(initial Gaussians, fitted FitResult, view) of frame 0."""
    seq = splat_sequence
    initial = init_from_rgbd(seq.rgb(0), seq.depth_m(0), seq.mask(0), seq.K, seq.gt_pose(0), stride_px=1)
    view = view_of(seq, 0)
    return initial, fit_gaussians(initial, [view], FitConfig(iterations=150)), view


def random_scene(n: int, seed: int = 0, dtype=torch.float32) -> Gaussians:
    """n random anisotropic Gaussians in a 10 cm cube around the object origin."""
    g = torch.Generator().manual_seed(seed)
    return Gaussians(means=(torch.rand(n, 3, generator=g) - 0.5) * 0.1,
                     log_scales=torch.log(torch.rand(n, 3, generator=g) * 0.003 + 0.001),
                     quats=torch.randn(n, 4, generator=g), opacity_logits=torch.randn(n, generator=g),
                     sh_dc=torch.randn(n, 3, generator=g), sh_rest=torch.randn(n, SH_REST, 3, generator=g) * 0.1
                     ).map(lambda t: t.to(dtype))


def camera(width: int, distance_m: float = 0.2, dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """(K, cam_from_obj) of a square image looking at the object origin from ``distance_m``."""
    f = 1.5 * width
    K = torch.tensor([[f, 0.0, (width - 1) / 2], [0.0, f, (width - 1) / 2], [0.0, 0.0, 1.0]], dtype=dtype)
    pose = torch.eye(4, dtype=dtype)
    pose[2, 3] = distance_m
    return K, pose
