"""Benchmark: Gaussian rasterizer forward+backward, and render-and-compare pose refinement per keyframe.

    .venv/bin/python benchmarks/bench_splat.py [--repeats 7] [--skip-dense] [--skip-pose] [--skip-raster]

Rasterizer rows: (5k Gaussians, 128x128) and (20k, 256x256), 2 threads, float32, loss = sum of colour,
depth and alpha; median milliseconds of forward+backward for the compiled kernel, the packed pure-torch
reference, and the naive dense implementation (every pixel against every Gaussian; the ratio baseline,
run in pixel chunks so that it fits in memory). Two scenes: "surface" — Gaussians initialised from a
synthetic RGB-D frame of the box, as the tracker and the offline fit use them — and "cloud" — random
Gaussians filling a cube (heavy overdraw, the pessimistic case).
Pose rows: seconds to refine a keyframe from a 3° / 5 mm perturbation with the tracker's settings.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from gtr.splat.gaussians import SH_REST, Gaussians, init_from_rgbd
from gtr.splat.rasterize import Crop, rasterize, rasterize_dense


def cloud_scene(n: int, width: int) -> tuple[Gaussians, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    scene = Gaussians((torch.rand(n, 3, generator=g) - 0.5) * 0.1,
                      torch.log(torch.rand(n, 3, generator=g) * 0.003 + 0.001), torch.randn(n, 4, generator=g),
                      torch.randn(n, generator=g), torch.randn(n, 3, generator=g), torch.zeros(n, SH_REST, 3))
    f = 1.5 * width
    K = torch.tensor([[f, 0, (width - 1) / 2], [0, f, (width - 1) / 2], [0, 0, 1.0]])
    pose = torch.eye(4)
    pose[2, 3] = 0.2
    return scene, K, pose


def surface_scene(n: int, width: int, frame) -> tuple[Gaussians, torch.Tensor, torch.Tensor]:
    """n Gaussians from the frame's RGB-D, seen by a camera whose square image the object fills."""
    rgb, depth, mask, K, pose = frame
    full = init_from_rgbd(rgb, depth, mask, K, pose, stride_px=1)
    keep = torch.randperm(len(full), generator=torch.Generator().manual_seed(0))[:n]
    scene = full.subset(keep)
    # Spread the kept samples' footprint so they still cover the surface.
    scene.log_scales.add_(0.5 * float(np.log(len(full) / max(n, 1))))
    ys, xs = np.nonzero(mask)
    extent = max(xs.max() - xs.min(), ys.max() - ys.min()) + 1
    zoom = width / extent
    cx, cy = (xs.max() + xs.min()) / 2, (ys.max() + ys.min()) / 2
    K_new = torch.tensor([[K[0, 0] * zoom, 0, (width - 1) / 2 + 0.0], [0, K[1, 1] * zoom, (width - 1) / 2], [0, 0, 1.0]],
                         dtype=torch.float32)
    K_new[0, 2] -= (cx - K[0, 2]) * zoom
    K_new[1, 2] -= (cy - K[1, 2]) * zoom
    return scene, K_new, torch.as_tensor(pose, dtype=torch.float32)


def time_forward_backward(fn, scene: Gaussians, repeats: int) -> float:
    leaves = [scene.means, scene.log_scales, scene.quats, scene.opacity_logits, scene.sh_dc]
    for t in leaves:
        t.requires_grad_(True)
    times = []
    for _ in range(repeats):
        for t in leaves:
            t.grad = None
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def rasterizer_rows(repeats: int, skip_dense: bool, frame) -> None:
    print("| scene | Gaussians | image | kernel ms | torch packed ms | naive dense ms | dense / kernel |")
    print("|---|---|---|---|---|---|---|")
    for scene_name in ("surface", "cloud"):
        for n, width in ((5000, 128), (20000, 256)):
            scene, K, pose = cloud_scene(n, width) if scene_name == "cloud" else surface_scene(n, width, frame)
            crop = Crop.full(width, width)

            def packed(backend: str) -> None:
                out = rasterize(scene, pose, K, crop, backend=backend)
                (out.rgb.sum() + out.depth.sum() + out.alpha.sum()).backward()

            def dense() -> None:
                rows_per_chunk = max(1, 2_000_000 // (n * width))
                for y0 in range(0, width, rows_per_chunk):
                    out = rasterize_dense(scene, pose, K, Crop(0, y0, width, min(y0 + rows_per_chunk, width)))
                    (out.rgb.sum() + out.depth.sum() + out.alpha.sum()).backward()

            kernel_ms = time_forward_backward(lambda: packed("kernel"), scene, repeats)
            torch_ms = time_forward_backward(lambda: packed("torch"), scene, max(3, repeats // 2))
            dense_ms = float("nan") if skip_dense else time_forward_backward(dense, scene, 3)
            print(f"| {scene_name} | {n} | {width}x{width} | {kernel_ms:.1f} | {torch_ms:.1f} | {dense_ms:.1f} | "
                  f"{dense_ms / kernel_ms:.1f}x |")


def pose_rows(repeats: int) -> None:
    from gtr.geometry import geodesic_deg, rotation_about
    from gtr.io.sequence import open_sequence
    from gtr.splat.keyframes import SplatRefineConfig
    from gtr.splat.pose import refine_pose
    from gtr.splat.fit import FitConfig, View, fit_gaussians
    from gtr.synth.generate import SynthSpec, generate_sequence
    from gtr.synth.trajectory import TurntableTrajectory

    print("\n| object | image | keyframe fit s | pose refinement s (median) | R° after | T mm after |")
    print("|---|---|---|---|---|---|")
    settings = SplatRefineConfig()
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("box", "bottle", "can"):
            spec = SynthSpec(object=name, frames=24, trajectory=TurntableTrajectory(turn_deg=120.0, tilt_deg=20.0))
            seq = open_sequence(generate_sequence(spec, Path(tmp) / name, progress=False))
            views = [View.from_numpy(seq.rgb(i), seq.depth_m(i), seq.mask(i), seq.K, seq.gt_pose(i)) for i in (0, 2)]
            start = time.perf_counter()
            model = init_from_rgbd(seq.rgb(0), seq.depth_m(0), seq.mask(0), seq.K, seq.gt_pose(0),
                                   stride_px=settings.stride_px)
            model = fit_gaussians(model, [views[0]], FitConfig(iterations=settings.fit_iterations, prune_every=0)
                                  ).gaussians
            fit_s = time.perf_counter() - start
            times, errors = [], []
            for seed in range(repeats):
                rng = np.random.default_rng(seed)
                axis, shift = rng.normal(size=3), rng.normal(size=3)
                gt = seq.gt_pose(2)
                init = gt.copy()
                init[:3, :3] = rotation_about(axis / np.linalg.norm(axis), np.deg2rad(3.0)) @ gt[:3, :3]
                init[:3, 3] += 0.005 * shift / np.linalg.norm(shift)
                start = time.perf_counter()
                result = refine_pose(model, views[1], init, settings.pose)
                times.append(time.perf_counter() - start)
                errors.append((geodesic_deg(result.ob_in_cam[:3, :3], gt[:3, :3]),
                               1000 * np.linalg.norm(result.ob_in_cam[:3, 3] - gt[:3, 3])))
            err = np.median(np.array(errors), axis=0)
            print(f"| {name} | 640x480 | {fit_s:.2f} | {statistics.median(times):.2f} | {err[0]:.2f} | {err[1]:.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--skip-dense", action="store_true")
    parser.add_argument("--skip-pose", action="store_true")
    parser.add_argument("--skip-raster", action="store_true", help="only the pose-refinement rows")
    args = parser.parse_args()
    torch.set_num_threads(2)
    torch.manual_seed(0)
    from gtr.io.sequence import open_sequence
    from gtr.synth.generate import SynthSpec, generate_sequence
    if not args.skip_raster:
        with tempfile.TemporaryDirectory() as tmp:
            seq = open_sequence(generate_sequence(SynthSpec(object="box", frames=2), Path(tmp) / "box",
                                                  progress=False))
            frame = (seq.rgb(0), seq.depth_m(0), seq.mask(0), seq.K, seq.gt_pose(0))
            rasterizer_rows(args.repeats, args.skip_dense, frame)
    if not args.skip_pose:
        pose_rows(max(3, args.repeats // 2))


if __name__ == "__main__":
    main()
