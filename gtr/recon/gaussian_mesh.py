"""The paper's shape extraction: fit 3DGS on all keyframes, render RGB-D from the vertices of an
icosphere around the object, TSDF-fuse the renders into a coloured mesh (DESIGN §5).

Frames: everything is in the object frame (metres); virtual cameras are OpenCV cameras looking at the
object centre; poses are object-in-camera 4x4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from gtr.geometry import look_at
from gtr.recon.tsdf import TsdfConfig, fuse_tsdf
from gtr.splat.fit import FitConfig, View, fit_gaussians
from gtr.splat.gaussians import Gaussians, init_from_rgbd
from gtr.splat.rasterize import Crop
from gtr.splat.render import render


@dataclass
class GaussianReconConfig:
    stride_px: int = 4               # one Gaussian per stride² masked pixels of every keyframe
    fit_iterations: int = 400        # Adam steps over all keyframes (one view per step)
    fit_downscale: int = 2           # keyframes fitted at 1/downscale resolution
    subdivisions: int = 2            # icosphere subdivision: 2 -> 162 views
    view_px: int = 256               # square virtual image size
    fov_deg: float = 40.0
    margin: float = 1.15             # radius margin so the object fits in every view
    min_alpha: float = 0.5           # rendered pixels with less coverage are not fused
    max_view_gap_deg: float = 60.0   # views farther than this from every keyframe's direction are skipped
    render: str = "torch"


def icosphere_views(centre: np.ndarray, object_radius_m: float, config: GaussianReconConfig
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(K [3, 3], poses [V, 4, 4]) of cameras on an icosphere's vertices looking at ``centre``.

    The distance frames a sphere of ``object_radius_m`` (times the margin) in the field of view.
    """
    sphere = trimesh.creation.icosphere(subdivisions=config.subdivisions)
    directions = np.asarray(sphere.vertices, np.float64)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    half = np.deg2rad(config.fov_deg) / 2
    distance = config.margin * object_radius_m / np.sin(half)
    f = (config.view_px / 2) / np.tan(half)
    K = np.array([[f, 0.0, (config.view_px - 1) / 2], [0.0, f, (config.view_px - 1) / 2], [0.0, 0.0, 1.0]])
    poses = [look_at(centre + distance * d, centre, np.array([0.0, 0.0, -1.0])) for d in directions]
    return K, np.stack(poses)


def fit_keyframe_gaussians(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], K: np.ndarray,
                           config: GaussianReconConfig, progress: bool = False) -> Gaussians:
    """Initialise Gaussians from every keyframe ``(rgb, depth_m, mask, ob_in_cam)`` and fit them jointly."""
    parts = [init_from_rgbd(rgb, depth, mask, K, pose, stride_px=config.stride_px)
             for rgb, depth, mask, pose in frames if mask.any()]
    if not parts:
        raise ValueError("no keyframe has a non-empty mask: nothing to reconstruct")
    initial = Gaussians.concat(parts)
    views = [View.from_numpy(rgb, depth, mask, K, pose).downscaled(config.fit_downscale)
             for rgb, depth, mask, pose in frames if mask.any()]
    if config.fit_iterations <= 0:
        return initial
    return fit_gaussians(initial, views, FitConfig(iterations=config.fit_iterations, render=config.render),
                         progress=progress).gaussians


def render_views(gaussians: Gaussians, K: np.ndarray, poses: np.ndarray, config: GaussianReconConfig,
                 progress: bool = False) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """RGB-D renders ``(rgb uint8, depth_m, mask, ob_in_cam)`` of every virtual view (depth = Σzαt / α)."""
    out = []
    K_t = torch.as_tensor(K, dtype=torch.float32)
    crop = Crop.full(config.view_px, config.view_px)
    iterator = poses
    if progress:
        from tqdm import tqdm
        iterator = tqdm(poses, desc="render views", unit="view", leave=False)
    with torch.no_grad():
        for pose in iterator:
            image = render(gaussians, torch.as_tensor(pose, dtype=torch.float32), K_t, crop, config.render)
            mask = (image.alpha >= config.min_alpha).numpy()
            rgb = np.clip(image.rgb.numpy() / np.maximum(image.alpha.numpy(), 1e-6)[..., None] * 255, 0, 255)
            depth = np.where(mask, image.expected_depth.numpy(), 0.0)
            out.append((rgb.astype(np.uint8), depth.astype(np.float32), mask, pose))
    return out


def object_bounds(gaussians: Gaussians) -> tuple[np.ndarray, float]:
    """(centre, radius) in metres of the opaque Gaussians' centres (robust to a few floaters)."""
    means = gaussians.means.detach().numpy()
    opaque = gaussians.opacities.detach().numpy() > 0.3
    points = means[opaque] if opaque.sum() > 10 else means
    low, high = np.percentile(points, 0.5, axis=0), np.percentile(points, 99.5, axis=0)
    centre = (low + high) / 2
    return centre, float(np.linalg.norm(high - low) / 2)


def observed_views(poses: np.ndarray, centre: np.ndarray, keyframe_poses: np.ndarray | None,
                   max_gap_deg: float) -> np.ndarray:
    """[V] bool: virtual views within ``max_gap_deg`` of some keyframe's viewing direction (object frame).

    A partial scan has no Gaussians on its unseen side; rendering it from there shows the back of the
    seen surface, which the TSDF would fuse as a second, wrong surface. Full scans keep all views.
    """
    if keyframe_poses is None or len(keyframe_poses) == 0:
        return np.ones(len(poses), bool)

    def directions(object_in_cam: np.ndarray) -> np.ndarray:
        eyes = np.stack([np.linalg.inv(p)[:3, 3] for p in object_in_cam]) - centre
        return eyes / np.linalg.norm(eyes, axis=1, keepdims=True)

    cosines = directions(poses) @ directions(np.asarray(keyframe_poses)).T
    return cosines.max(axis=1) >= np.cos(np.deg2rad(max_gap_deg))


def gaussian_mesh_inputs(gaussians: Gaussians, config: GaussianReconConfig, progress: bool = False,
                         keyframe_poses: np.ndarray | None = None
                         ) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], np.ndarray]:
    """(views, K): the icosphere renders of a fitted model, framed on its opaque Gaussians (only the
    views near an observed direction when ``keyframe_poses`` are given)."""
    centre, radius = object_bounds(gaussians)
    K, poses = icosphere_views(centre, radius, config)
    poses = poses[observed_views(poses, centre, keyframe_poses, config.max_view_gap_deg)]
    return render_views(gaussians, K, poses, config, progress), K


def gaussian_mesh(gaussians: Gaussians, tsdf: TsdfConfig, config: GaussianReconConfig,
                  progress: bool = False, keyframe_poses: np.ndarray | None = None) -> trimesh.Trimesh:
    """Render the icosphere views of a fitted model and TSDF-fuse them (largest component kept)."""
    views, K = gaussian_mesh_inputs(gaussians, config, progress, keyframe_poses)
    return fuse_tsdf(views, K, tsdf)
