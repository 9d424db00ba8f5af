"""CPU ray-casting renderer for synthetic RGB-D frames (open3d RaycastingScene).

Renders an object (its own frame) at a pose ``ob_in_cam`` in front of a static textured wall:
depth (camera z, metres), object mask, and Lambertian shading under a directional light that is
fixed in the camera frame (so, as in a real turntable capture, shading does not turn with the object).
Only the object's projected bounding rectangle is ray-cast; the wall is analytic and pre-rendered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import trimesh

from gtr.geometry import pixel_grid
from gtr.synth import textures as tx
from gtr.synth.objects import SynthObject


@dataclass
class RenderedFrame:
    """rgb [H, W, 3] float32 in [0, 1]; depth [H, W] float32 metres (0 = no surface); mask [H, W] bool."""

    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray


@dataclass
class Lighting:
    """Directional light fixed in the camera frame; ``towards_light`` is a camera-frame unit vector."""

    towards_light: tuple[float, float, float] = (-0.35, -0.65, -0.68)
    ambient: float = 0.35
    diffuse: float = 0.75


def default_intrinsics(width: int = 640, height: int = 480) -> np.ndarray:
    """A RealSense-like pinhole camera (fx = fy = 615 px at 640x480)."""
    f = 615.0 * width / 640.0
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


class Wall:
    """A static textured plane behind the object: ``normal . x = offset`` in the camera frame."""

    def __init__(self, rng: np.random.Generator, distance_m: float = 1.1,
                 normal: tuple[float, float, float] = (0.18, -0.12, -1.0)):
        self.normal = np.asarray(normal, np.float64) / np.linalg.norm(normal)
        self.offset = float(self.normal @ np.array([0.0, 0.0, distance_m]))
        busy = tx.print_texture(1024, rng, n_shapes=45, n_words=10, base=(0.7, 0.68, 0.62))
        self.texture = 0.55 * busy + 0.45 * np.array([0.62, 0.6, 0.56], np.float32)  # a calm, textured wall

    def render(self, rays_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Colour [H, W, 3] and depth [H, W] of the wall for camera rays [H, W, 3] with z = 1."""
        depth = self.offset / (rays_cam @ self.normal)
        points = rays_cam * depth[..., None]
        u = points[..., 0].ravel() / 1.5
        v = points[..., 1].ravel() / 1.5
        colour = tx.sample(self.texture, u, v).reshape(rays_cam.shape) * 0.8
        return colour.astype(np.float32), depth.astype(np.float32)


class RaycastRenderer:
    """Renders one ``SynthObject`` with camera intrinsics ``K`` [3, 3] at ``width`` x ``height``."""

    def __init__(self, obj: SynthObject, K: np.ndarray, width: int, height: int, wall: Wall | None,
                 lighting: Lighting = Lighting()):
        self.obj = obj
        self.K = np.asarray(K, np.float64)
        self.width, self.height = width, height
        self.lighting = lighting
        # Split vertices at sharp edges so interpolated normals are smooth on curves, crisp at edges.
        shading = trimesh.graph.smooth_shade(obj.mesh, angle=np.radians(35.0))
        self.vertices = np.asarray(shading.vertices, np.float64)
        self.faces = np.asarray(shading.faces, np.int64)
        self.vertex_normals = np.asarray(shading.vertex_normals, np.float64)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(self.vertices.astype(np.float32)),
                                 o3d.core.Tensor(self.faces.astype(np.uint32)))
        u, v = pixel_grid(height, width)
        self.rays_cam = np.stack([(u - self.K[0, 2]) / self.K[0, 0], (v - self.K[1, 2]) / self.K[1, 1],
                                  np.ones_like(u)], axis=-1)
        self.corners = trimesh.bounds.corners(obj.mesh.bounds)
        if wall is not None:
            self.background_rgb, self.background_depth = wall.render(self.rays_cam)
        else:
            self.background_rgb = np.zeros((height, width, 3), np.float32)
            self.background_depth = np.full((height, width), np.inf, np.float32)

    def _object_rectangle(self, ob_in_cam: np.ndarray) -> tuple[int, int, int, int] | None:
        """Pixel rectangle (u0, v0, u1, v1), end-exclusive, that holds the object's projection."""
        corners = self.corners @ ob_in_cam[:3, :3].T + ob_in_cam[:3, 3]
        if np.any(corners[:, 2] <= 1e-3):
            return 0, 0, self.width, self.height
        uv = corners[:, :2] / corners[:, 2:] * [self.K[0, 0], self.K[1, 1]] + [self.K[0, 2], self.K[1, 2]]
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 2
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 3
        u0, v0 = max(u0, 0), max(v0, 0)
        u1, v1 = min(u1, self.width), min(v1, self.height)
        return None if u0 >= u1 or v0 >= v1 else (u0, v0, u1, v1)

    def render(self, ob_in_cam: np.ndarray) -> RenderedFrame:
        """Render the object at ``ob_in_cam`` (4x4, object-in-camera) over the wall."""
        rgb = self.background_rgb.copy()
        depth = self.background_depth.copy()
        mask = np.zeros((self.height, self.width), bool)
        rect = self._object_rectangle(ob_in_cam)
        if rect is not None:
            u0, v0, u1, v1 = rect
            self._render_object(ob_in_cam, (slice(v0, v1), slice(u0, u1)), rgb, depth, mask)
        depth[~np.isfinite(depth)] = 0.0
        return RenderedFrame(rgb, depth, mask)

    def _render_object(self, ob_in_cam: np.ndarray, window: tuple[slice, slice],
                       rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray) -> None:
        rot, trans = ob_in_cam[:3, :3], ob_in_cam[:3, 3]
        rays = self.rays_cam[window].reshape(-1, 3)
        dirs_obj = rays @ rot  # R^T d, so the t of a hit is its camera z (rays have z = 1)
        origin_obj = -rot.T @ trans
        query = np.concatenate([np.broadcast_to(origin_obj, dirs_obj.shape), dirs_obj], axis=1)
        result = self.scene.cast_rays(o3d.core.Tensor(query.astype(np.float32)))
        t_hit = result["t_hit"].numpy().astype(np.float64)
        hit = np.isfinite(t_hit) & (t_hit < depth[window].ravel())
        if not np.any(hit):
            return
        tri = self.faces[result["primitive_ids"].numpy()[hit].astype(np.int64)]
        bary_uv = result["primitive_uvs"].numpy()[hit].astype(np.float64)
        weights = np.column_stack([1.0 - bary_uv.sum(axis=1), bary_uv])
        points_obj = origin_obj + dirs_obj[hit] * t_hit[hit, None]
        normals_obj = np.einsum("nk,nkd->nd", weights, self.vertex_normals[tri])
        normals_obj /= np.linalg.norm(normals_obj, axis=1, keepdims=True) + 1e-12
        albedo = self.obj.albedo(points_obj, normals_obj)
        light = np.asarray(self.lighting.towards_light, np.float64)
        light /= np.linalg.norm(light)
        lambert = np.clip((normals_obj @ rot.T) @ light, 0.0, None)
        shade = self.lighting.ambient + self.lighting.diffuse * lambert
        colour = np.clip(albedo * shade[:, None], 0.0, 1.0)

        win_rgb = rgb[window].reshape(-1, 3)
        win_depth = depth[window].ravel()
        win_mask = mask[window].ravel()
        win_rgb[hit] = colour
        win_depth[hit] = t_hit[hit]
        win_mask[hit] = True
        rgb[window] = win_rgb.reshape(rgb[window].shape)
        depth[window] = win_depth.reshape(depth[window].shape)
        mask[window] = win_mask.reshape(mask[window].shape)
