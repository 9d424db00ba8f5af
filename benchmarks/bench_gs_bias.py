"""Benchmark: spin bias of 3DGS render-and-compare on the axis-symmetric objects (issue 4, target 3).

    .venv/bin/python benchmarks/bench_gs_bias.py [--objects can,bottle] [--frame 20]

A keyframe model is built as the tracker builds it (``KeyframeSplats``: Gaussians from the keyframe's
RGB-D at its ground-truth pose, 20 Adam steps on its own view) and compared with a later frame of the
benchmark turntable (4° per frame, noise-free) rotated about the turntable axis by a spin s. Rows per
view gap between keyframe and frame (0° = the keyframe's own view; the tracker compares a new keyframe
with its one nearest keyframe, about 12° back; "pool of 3" = the three keyframes 12/24/36° back, rendered
together, as the tracker did with ``neighbours: 3``):

- render argmin: the spin (°) that minimises the render-and-compare loss (``pose_loss``, at half
  resolution and at full resolution, the tracker's level); 0 would be unbiased;
- point argmin: the same for a reference without splatting: the keyframe's back-projected pixels,
  projected into the frame and compared with it bilinearly sampled, in the same locally normalised grey
  (L1); it measures what the images themselves favour (shading, texture), not the Gaussians;
- refined: the signed spin error (°) of ``refine_pose`` with the tracker's settings started at the truth.

Negative = lagging behind the rotation (toward the keyframe's view). ``--flat`` renders with ambient
light only, which takes the shading out.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import torch
from scipy.ndimage import map_coordinates
from scipy.spatial.transform import Rotation

from gtr.geometry import backproject, invert_pose, project, transform_points
from gtr.splat.fit import View
from gtr.splat.keyframes import KeyframeSplats, SplatRefineConfig
from gtr.splat.pose import normalised_grey, pose_loss, refine_pose
from gtr.synth.objects import make_object
from gtr.synth.render import Lighting, RaycastRenderer, Wall, default_intrinsics
from gtr.synth.trajectory import TurntableTrajectory

SPINS_DEG = np.arange(-4.0, 2.001, 0.25)
GAPS_FRAMES = (0, 3, 6, 9)


def spun(pose: np.ndarray, axis: np.ndarray, spin_deg: float) -> np.ndarray:
    """``pose`` rotated by ``spin_deg`` about the camera-frame ``axis`` through the object origin."""
    out = pose.copy()
    out[:3, :3] = Rotation.from_rotvec(np.radians(spin_deg) * axis).as_matrix() @ pose[:3, :3]
    return out


def argmin_deg(values: list[float]) -> float:
    """Spin of the smallest value, refined by a parabola through it and its neighbours."""
    v = np.asarray(values)
    k = int(np.nanargmin(v))
    if 0 < k < len(v) - 1 and np.all(np.isfinite(v[k - 1:k + 2])):
        denominator = v[k - 1] - 2 * v[k] + v[k + 1]
        if denominator > 0:
            return float(SPINS_DEG[k] + 0.5 * (v[k - 1] - v[k + 1]) / denominator * (SPINS_DEG[1] - SPINS_DEG[0]))
    return float(SPINS_DEG[k])


def grey(rgb: np.ndarray, sigma_px: float) -> np.ndarray:
    return normalised_grey(torch.as_tensor(rgb, dtype=torch.float32) / 255.0, sigma_px).numpy()


def point_losses(frames: dict, K: np.ndarray, keyframe: int, target: int, axis: np.ndarray, sigma_px: float
                 ) -> list[float]:
    """L1 normalised grey of the keyframe's back-projected pixels against the frame at their projections."""
    rgb_k, depth_k, mask_k, pose_k = frames[keyframe]
    rgb_t, depth_t, _, pose_t = frames[target]
    obj = transform_points(invert_pose(pose_k), backproject(depth_k, K, mask_k))
    grey_k = grey(rgb_k, sigma_px)[mask_k & (depth_k > 0)]  # backproject's row-major pixel order
    grey_t = grey(rgb_t, sigma_px)
    out = []
    for spin in SPINS_DEG:
        p = transform_points(spun(pose_t, axis, spin), obj)
        pu, pv = project(p, K).T
        iu = np.clip(np.round(pu).astype(int), 0, grey_t.shape[1] - 1)
        iv = np.clip(np.round(pv).astype(int), 0, grey_t.shape[0] - 1)
        visible = np.abs(depth_t[iv, iu] - p[:, 2]) < 0.003
        sampled = map_coordinates(grey_t, [pv, pu], order=1, mode="nearest")
        out.append(float(np.abs(sampled - grey_k)[visible].mean()))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--objects", default="can,bottle")
    parser.add_argument("--frame", type=int, default=20, help="the compared frame of the 120-frame turntable")
    parser.add_argument("--flat", action="store_true", help="ambient light only (no shading)")
    args = parser.parse_args()
    torch.set_num_threads(2)
    K = default_intrinsics()
    poses = TurntableTrajectory().poses(120)
    t = args.frame
    print("| object | view gap | render argmin ° (1/2 / full res) | point argmin ° | refined from truth: spin ° |")
    print("|---|---|---|---|---|")
    lighting = Lighting(ambient=1.0, diffuse=0.0) if args.flat else Lighting()
    config = SplatRefineConfig(mode="gs")
    for name in args.objects.split(","):
        renderer = RaycastRenderer(make_object(name, seed=0), K, 640, 480, Wall(np.random.default_rng(1)), lighting)
        frames = {}
        for index in sorted({t - 1, t} | {t - g for g in GAPS_FRAMES}):
            frame = renderer.render(poses[index])
            depth = np.round(frame.depth * 1000.0) / 1000.0  # the stored millimetre depth
            frames[index] = ((frame.rgb * 255.0 + 0.5).astype(np.uint8), np.where(frame.mask, depth, 0.0),
                             frame.mask, poses[index])
        axis = Rotation.from_matrix(poses[t][:3, :3] @ poses[t - 1][:3, :3].T).as_rotvec()
        axis /= np.linalg.norm(axis)
        rgb, depth, mask, pose = frames[t]
        view = View.from_numpy(rgb, depth, mask, K, pose)
        cases = [(f"{4 * g}°", [t - g]) for g in GAPS_FRAMES] + [("pool of 3: 12/24/36°", [t - 3, t - 6, t - 9])]
        for label, keyframes in cases:
            pool = KeyframeSplats(K, replace(config, neighbours=len(keyframes)))
            for k in keyframes:
                pool.add(k, *frames[k])
            model = pool.model_near(pose)
            render_min = [argmin_deg([pose_loss(model, view, spun(pose, axis, s), config.pose, level)
                                      for s in SPINS_DEG]) for level in (2, 1)]
            point = np.mean([argmin_deg(point_losses(frames, K, k, t, axis, config.pose.normalise_sigma_px))
                             for k in keyframes])
            refined = refine_pose(model, view, pose, config.pose).ob_in_cam
            error = Rotation.from_matrix(refined[:3, :3] @ pose[:3, :3].T).as_rotvec()
            print(f"| {name} | {label} | {render_min[0]:+.2f} / {render_min[1]:+.2f} | {point:+.2f} | "
                  f"{np.degrees(error @ axis):+.2f} |", flush=True)


if __name__ == "__main__":
    main()
