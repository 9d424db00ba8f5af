"""The paper's shape extraction: fit 3DGS on all keyframes, render RGB-D from the vertices of an
icosphere around the object, TSDF-fuse the renders into a coloured mesh (README "Offline reconstruction").

Frames: everything is in the object frame (metres); virtual cameras are OpenCV cameras looking at the
object centre; poses are object-in-camera 4x4.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
import trimesh

from gtr.geometry import look_at, project, transform_points
from gtr.recon.tsdf import TsdfConfig, fuse_tsdf
from gtr.splat.fit import FitConfig, View, fit_gaussians
from gtr.splat.gaussians import Gaussians, init_from_rgbd, surface_normals
from gtr.splat.rasterize import Crop
from gtr.splat.render import render


@dataclass
class GaussianReconConfig:
    stride_px: int = 4               # one Gaussian per stride² masked pixels of every keyframe
    init_voxel_m: float = 0.002      # ... then one per cube of this size, nearest its centre (metres; 0 = every
                                     # sample kept: 3.6x slower fit, thicker mesh, +0.75 dB keyframe PSNR)
    depth_median_px: int = 5         # keyframe depth is median-filtered (3 or 5 px; 0 = off) before use
    fit_iterations: int = 400        # Adam steps over all keyframes (one view per step)
    fit_downscale: int = 2           # keyframes fitted at 1/downscale resolution
    subdivisions: int = 2            # icosphere subdivision: 2 -> 162 views
    view_px: int = 256               # square virtual image size
    fov_deg: float = 40.0
    margin: float = 1.15             # radius margin so the object fits in every view
    min_alpha: float = 0.5           # rendered pixels with less coverage are not fused
    max_view_gap_deg: float = 30.0   # views farther than this from every keyframe's direction are skipped
    one_sided: bool = True           # render each Gaussian only from the side its keyframes saw it from
    visible_tol_m: float = 0.01      # a keyframe sees a Gaussian when its depth there agrees this well
    facing_cos: float = 0.2          # one-sided: drawn where cos(normal, direction to the camera) exceeds this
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


Keyframe = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]   # (rgb uint8, depth_m, mask, ob_in_cam)


def smoothed_depth(frames: list[Keyframe], median_px: int) -> list[Keyframe]:
    """The keyframes with their depth median-filtered over ``median_px`` pixels (0 or 1: unchanged).

    Noisy depth scatters the initial Gaussians along the rays, and the front-most of the scattered
    layer then dominates every render: the fused surface sits outside the true one by about the noise.
    A median keeps depth edges (holes stay holes: a pixel that was invalid stays invalid).
    """
    if median_px <= 1:
        return frames
    if median_px not in (3, 5):
        raise ValueError(f"depth_median_px must be 0, 3 or 5 (cv2.medianBlur on 16-bit depth). Got {median_px}")
    out = []
    for rgb, depth, mask, pose in frames:
        depth_mm = np.round(np.clip(depth, 0.0, 65.0) * 1000.0).astype(np.uint16)
        filtered = cv2.medianBlur(depth_mm, median_px).astype(np.float32) / 1000.0
        out.append((rgb, np.where(depth > 0, filtered, 0.0).astype(np.float32), mask, pose))
    return out


def fit_keyframe_gaussians(frames: list[Keyframe], K: np.ndarray, config: GaussianReconConfig,
                           progress: bool = False) -> Gaussians:
    """Initialise Gaussians from every keyframe ``(rgb, depth_m, mask, ob_in_cam)``, thin them to one per
    ``init_voxel_m`` cube (object frame) and fit them jointly (on the median-filtered depth)."""
    frames = smoothed_depth(frames, config.depth_median_px)
    parts = [init_from_rgbd(rgb, depth, mask, K, pose, stride_px=config.stride_px)
             for rgb, depth, mask, pose in frames if mask.any()]
    if not parts:
        raise ValueError("no keyframe has a non-empty mask: nothing to reconstruct")
    initial = Gaussians.concat(parts).thinned(config.init_voxel_m)
    views = [View.from_numpy(rgb, depth, mask, K, pose).downscaled(config.fit_downscale)
             for rgb, depth, mask, pose in frames if mask.any()]
    if config.fit_iterations <= 0:
        return initial
    return fit_gaussians(initial, views, FitConfig(iterations=config.fit_iterations, render=config.render),
                         progress=progress).gaussians


def outward_normals(gaussians: Gaussians, keyframes: list[Keyframe], K: np.ndarray, config: GaussianReconConfig
                    ) -> np.ndarray:
    """[N, 3] each Gaussian's outward unit surface normal (object frame); zero where no keyframe sees it.

    A keyframe sees a Gaussian when its mean projects inside the mask and the depth there agrees within
    ``visible_tol_m``; the normal is the mean over those keyframes of the depth map's normal at that
    pixel (from depth differences, so it faces the camera that measured it). A plane fit over the
    Gaussians' means is no substitute: after fitting they form a layer about as thick as their spacing.
    """
    means = gaussians.means.detach().numpy().astype(np.float64)
    total = np.zeros_like(means)
    for _, depth, mask, ob_in_cam in keyframes:
        cam = transform_points(ob_in_cam, means)
        z = cam[:, 2]
        front = z > 1e-6
        pixels = np.round(project(np.where(front[:, None], cam, 1.0), K)).astype(np.int64)
        u, v = pixels[:, 0], pixels[:, 1]
        inside = front & (u >= 0) & (v >= 0) & (u < depth.shape[1]) & (v < depth.shape[0])
        ui, vi = np.where(inside, u, 0), np.where(inside, v, 0)
        visible = np.flatnonzero(inside & mask[vi, ui] & (np.abs(depth[vi, ui] - z) < config.visible_tol_m))
        if len(visible) == 0:
            continue
        normals_cam, _ = surface_normals(u[visible], v[visible], depth, K)
        total[visible] += normals_cam @ ob_in_cam[:3, :3]     # camera -> object frame: R^T n
    length = np.linalg.norm(total, axis=1, keepdims=True)
    return total / np.maximum(length, 1e-12)


def render_views(gaussians: Gaussians, K: np.ndarray, poses: np.ndarray, config: GaussianReconConfig,
                 progress: bool = False, normals: np.ndarray | None = None
                 ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """RGB-D renders ``(rgb uint8, depth_m, mask, ob_in_cam)`` of every virtual view (depth = Σzαt / α).

    With ``normals`` [N, 3] (object frame) a Gaussian is rendered only in views that face its front:
    seen from behind, a partial scan's surface would otherwise be fused a second time as its back.
    """
    out = []
    means = gaussians.means.detach().numpy()
    unseen = None if normals is None else ~normals.any(axis=1)   # no normal: drawn from every side
    K_t = torch.as_tensor(K, dtype=torch.float32)
    crop = Crop.full(config.view_px, config.view_px)
    iterator = poses
    if progress:
        from tqdm import tqdm
        iterator = tqdm(poses, desc="render views", unit="view", leave=False)
    with torch.no_grad():
        for pose in iterator:
            shown = gaussians
            if normals is not None:
                eye = np.linalg.inv(pose)[:3, 3]
                towards = eye - means
                cos = (towards * normals).sum(1) / np.linalg.norm(towards, axis=1)
                shown = gaussians.subset(torch.as_tensor((cos > config.facing_cos) | unseen))
            image = render(shown, torch.as_tensor(pose, dtype=torch.float32), K_t, crop, config.render)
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
    seen surface, which the TSDF would fuse as a second, wrong surface. A full turntable scan keeps
    about 100 of the 162 icosphere views at 30° (the poles are never observed).
    """
    if keyframe_poses is None or len(keyframe_poses) == 0:
        return np.ones(len(poses), bool)

    def directions(object_in_cam: np.ndarray) -> np.ndarray:
        eyes = np.stack([np.linalg.inv(p)[:3, 3] for p in object_in_cam]) - centre
        return eyes / np.linalg.norm(eyes, axis=1, keepdims=True)

    cosines = directions(poses) @ directions(np.asarray(keyframe_poses)).T
    return cosines.max(axis=1) >= np.cos(np.deg2rad(max_gap_deg))


def gaussian_mesh_inputs(gaussians: Gaussians, config: GaussianReconConfig, progress: bool = False,
                         keyframes: list[Keyframe] | None = None, keyframe_K: np.ndarray | None = None
                         ) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], np.ndarray]:
    """(views, K): the icosphere renders of a fitted model, framed on its opaque Gaussians.

    With the ``keyframes`` (and their intrinsics ``keyframe_K``) only views within ``max_view_gap_deg``
    of an observed direction are rendered and, with ``config.one_sided``, each Gaussian only from its
    front (a Gaussian no keyframe sees has no normal and is drawn from every side).
    """
    normals = None
    keyframe_poses = None
    if keyframes:
        if keyframe_K is None:
            raise ValueError("gaussian_mesh_inputs: keyframes were given without their intrinsics keyframe_K")
        keyframe_poses = np.stack([frame[3] for frame in keyframes])
        if config.one_sided:
            normals = outward_normals(gaussians, smoothed_depth(keyframes, config.depth_median_px),
                                      keyframe_K, config)
    centre, radius = object_bounds(gaussians)
    K, poses = icosphere_views(centre, radius, config)
    poses = poses[observed_views(poses, centre, keyframe_poses, config.max_view_gap_deg)]
    return render_views(gaussians, K, poses, config, progress, normals), K


def gaussian_mesh(gaussians: Gaussians, tsdf: TsdfConfig, config: GaussianReconConfig, progress: bool = False,
                  keyframes: list[Keyframe] | None = None, keyframe_K: np.ndarray | None = None
                  ) -> trimesh.Trimesh:
    """Render the icosphere views of a fitted model and TSDF-fuse them (largest component kept)."""
    views, K = gaussian_mesh_inputs(gaussians, config, progress, keyframes, keyframe_K)
    return fuse_tsdf(views, K, tsdf)
