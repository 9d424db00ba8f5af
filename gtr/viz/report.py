"""The run's visual report: the 3DGS and the mesh from six orthogonal views, and the trajectory plot.

Views are in the object frame, which is the first camera's frame moved to the object centre (README "Input", conventions:
x right, y down, z away from the first camera): "front" looks from the first camera's side (−z), "back"
from +z, "left"/"right" from −x/+x, "top" from −y (up), "bottom" from +y. Images are uint8 RGB.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import torch
import trimesh

from gtr.geometry import geodesic_deg, look_at
from gtr.splat.gaussians import Gaussians
from gtr.splat.rasterize import Crop, rasterize

SIX_VIEWS = {"left": (-1, 0, 0), "front": (0, 0, -1), "right": (1, 0, 0), "back": (0, 0, 1),
             "top": (0, -1, 0), "bottom": (0, 1, 0)}


def _camera(centre: np.ndarray, radius: float, size: int, fov_deg: float = 35.0):
    half = np.deg2rad(fov_deg) / 2
    distance = 1.2 * radius / np.sin(half)
    f = (size / 2) / np.tan(half)
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    return K, {name: look_at(centre + distance * np.array(d, float), centre) for name, d in SIX_VIEWS.items()}


def render_gaussian_views(gaussians: Gaussians, centre: np.ndarray, radius: float, size: int = 256
                          ) -> dict[str, np.ndarray]:
    K, poses = _camera(centre, radius, size)
    out = {}
    with torch.no_grad():
        for name, pose in poses.items():
            image = rasterize(gaussians, torch.as_tensor(pose, dtype=torch.float32),
                              torch.as_tensor(K, dtype=torch.float32), Crop.full(size, size),
                              background=torch.ones(3))
            out[name] = (image.rgb.clamp(0, 1).numpy() * 255).astype(np.uint8)
    return out


def render_mesh_views(mesh: trimesh.Trimesh, centre: np.ndarray, radius: float, size: int = 256
                      ) -> dict[str, np.ndarray]:
    """Ray-cast the mesh (vertex colours, head-light Lambert shading) from the six views."""
    K, poses = _camera(centre, radius, size)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    colours = (np.asarray(mesh.visual.vertex_colors)[:, :3].astype(np.float32) / 255.0
               if mesh.visual.kind == "vertex" else np.full((len(mesh.vertices), 3), 0.7, np.float32))
    faces = np.asarray(mesh.faces)
    v, u = np.mgrid[0:size, 0:size].astype(np.float64)
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    rays_cam /= np.linalg.norm(rays_cam, axis=1, keepdims=True)
    out = {}
    for name, pose in poses.items():
        cam_to_obj = np.linalg.inv(pose)
        directions = rays_cam @ cam_to_obj[:3, :3].T
        origins = np.broadcast_to(cam_to_obj[:3, 3], directions.shape)
        hits = scene.cast_rays(o3d.core.Tensor(np.concatenate([origins, directions], 1).astype(np.float32)))
        hit = np.isfinite(hits["t_hit"].numpy())
        ids = hits["primitive_ids"].numpy()[hit]
        uv = hits["primitive_uvs"].numpy()[hit]
        normals = hits["primitive_normals"].numpy()[hit]
        bary = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], 1)
        colour = (colours[faces[ids]] * bary[..., None]).sum(1)
        shade = 0.35 + 0.65 * np.abs((normals * directions[hit]).sum(1))
        image = np.ones((size * size, 3), np.float32)
        image[hit] = colour * shade[:, None]
        out[name] = (np.clip(image, 0, 1).reshape(size, size, 3) * 255).astype(np.uint8)
    return out


def _label(image: np.ndarray, text: str) -> np.ndarray:
    image = image.copy()
    cv2.putText(image, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
    return image


def six_view_sheet(rows: dict[str, dict[str, np.ndarray]]) -> np.ndarray:
    """One row per model (e.g. "3DGS", "mesh"), one column per view, labelled."""
    lines = [np.concatenate([_label(views[name], f"{row} {name}") for name in SIX_VIEWS], axis=1)
             for row, views in rows.items()]
    return np.concatenate(lines, axis=0)


def mask_overlay(rgb: np.ndarray, mask: np.ndarray, occluder: np.ndarray | None, size: int = 256) -> np.ndarray:
    """[size, size, 3] RGB tile: the frame with the object mask tinted green and the occluder red,
    letterboxed to a square."""
    image = rgb.astype(np.float32)
    image[mask] = 0.5 * image[mask] + 0.5 * np.array([40, 220, 40])
    if occluder is not None:
        image[occluder] = 0.5 * image[occluder] + 0.5 * np.array([230, 40, 40])
    h, w = mask.shape
    scale = size / max(h, w)
    small = cv2.resize(image.astype(np.uint8), (max(1, round(w * scale)), max(1, round(h * scale))),
                       interpolation=cv2.INTER_AREA)
    tile = np.full((size, size, 3), 255, np.uint8)
    top, left = (size - small.shape[0]) // 2, (size - small.shape[1]) // 2
    tile[top:top + small.shape[0], left:left + small.shape[1]] = small
    return tile


def mask_row(tiles: list[tuple[str, np.ndarray]], columns: int = len(SIX_VIEWS)) -> np.ndarray:
    """One labelled row of ``columns`` tiles (blank where fewer are given)."""
    blank = np.full_like(tiles[0][1], 255) if tiles else np.full((256, 256, 3), 255, np.uint8)
    cells = [_label(tile, text) for text, tile in tiles[:columns]] + [blank] * max(0, columns - len(tiles))
    return np.concatenate(cells, axis=1)


def _panel(series: dict[str, tuple[np.ndarray, tuple[int, int, int]]], title: str, unit: str,
           width: int = 900, height: int = 260) -> np.ndarray:
    canvas = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 60, 20, 28, 30
    values = np.concatenate([v[np.isfinite(v)] for v, _ in series.values()] or [np.zeros(1)])
    low, high = float(values.min()), float(values.max())
    if high - low < 1e-9:
        high = low + 1.0
    n = max(len(v) for v, _ in series.values())
    cv2.rectangle(canvas, (left, top), (width - right, height - bottom), (180, 180, 180), 1)
    cv2.putText(canvas, title, (left, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for frac in (0.0, 0.5, 1.0):
        y = int(top + (1 - frac) * (height - top - bottom))
        cv2.putText(canvas, f"{low + frac * (high - low):.3g}{unit}", (2, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    (60, 60, 60), 1, cv2.LINE_AA)
    cv2.putText(canvas, f"frame 0 .. {n - 1}", (left, height - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (60, 60, 60), 1)
    legend_x = width - right - 10
    for i, (name, (v, colour)) in enumerate(series.items()):
        xs = left + np.arange(len(v)) / max(n - 1, 1) * (width - left - right)
        ys = top + (1 - (v - low) / (high - low)) * (height - top - bottom)
        ok = np.isfinite(ys)
        points = np.stack([xs[ok], ys[ok]], 1).astype(np.int32)
        if len(points) > 1:
            cv2.polylines(canvas, [points], False, colour, 1, cv2.LINE_AA)
        size = cv2.getTextSize(name, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)[0][0]
        cv2.putText(canvas, name, (legend_x - size, top + 14 + 14 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1,
                    cv2.LINE_AA)
    return canvas


def trajectory_plot(poses: np.ndarray, gt: np.ndarray | None = None) -> np.ndarray:
    """Rotation angle from frame 0 (degrees) and translation (mm, relative to frame 0) over frames; estimated
    solid colours, ground truth (already aligned to the estimate's first frame by the caller) grey."""
    def angle(p):
        return np.array([geodesic_deg(x[:3, :3], p[0][:3, :3]) for x in p])

    def shift(p, k):
        return (p[:, k, 3] - p[0, k, 3]) * 1000.0

    rot = {"estimated": (angle(poses), (200, 40, 40))}
    trans = {f"{a} est": (shift(poses, k), c) for k, (a, c) in enumerate(zip("xyz", [(200, 40, 40), (40, 150, 40),
                                                                                 (40, 40, 200)]))}
    if gt is not None:
        rot["ground truth"] = (angle(gt), (120, 120, 120))
        trans.update({f"{a} gt": (shift(gt, k), (150, 150, 150)) for k, a in enumerate("xyz")})
    return np.concatenate([_panel(rot, "rotation from frame 0 (deg)", ""),
                           _panel(trans, "translation from frame 0 (camera frame)", "mm")], axis=0)


def write_png(path: str | Path, image_rgb: np.ndarray) -> Path:
    path = Path(path)
    if not cv2.imwrite(str(path), cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: could not write the PNG")
    return path
