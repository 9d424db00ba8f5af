"""CPU ray-casting renderer for synthetic RGB-D frames (open3d RaycastingScene).

Renders an object (its own frame) at a pose ``ob_in_cam`` in front of a static textured wall:
depth (camera z, metres), object mask, and Lambertian shading under a directional light that is
fixed in the camera frame (so, as in a real turntable capture, shading does not turn with the object).
Only the object's projected bounding rectangle is ray-cast; the wall is analytic and pre-rendered.

Optional scene parts (``SynthSpec.variety = random``, ``gtr.synth.scene``): a textured support surface
under the object, a specular lobe (Blinn–Phong), cast shadows and self-shadowing (shadow rays toward
the light against the object and the occluder), and an occluder (a hand) moving in front of the object;
the object mask holds only the object's visible pixels.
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
    """rgb [H, W, 3] float32 in [0, 1]; depth [H, W] float32 metres (0 = no surface); mask [H, W] bool
    (visible object pixels); occluder [H, W] bool (visible occluder pixels, all False without one)."""

    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    occluder: np.ndarray | None = None


@dataclass
class Lighting:
    """Directional light fixed in the camera frame; ``towards_light`` is a camera-frame unit vector."""

    towards_light: tuple[float, float, float] = (-0.35, -0.65, -0.68)
    ambient: float = 0.35
    diffuse: float = 0.75
    shadows: bool = False       # cast shadows and self-shadowing (shadow rays toward the light)

    def direction(self) -> np.ndarray:
        light = np.asarray(self.towards_light, np.float64)
        return light / np.linalg.norm(light)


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


class _Caster:
    """Ray casting against one watertight mesh in its own frame, with smooth shading normals."""

    def __init__(self, mesh: trimesh.Trimesh, max_edge_share: float = 0.0):
        # With ``max_edge_share`` > 0, long triangles are first cut to that share of the mesh's diagonal:
        # a vertex normal averaged over a rim's chamfer would otherwise be interpolated down a can's whole
        # side, the lit side would carry a shading normal that its geometry (and so its shadow rays)
        # contradicts, and a hard shadow band would run along the terminator and move with the facets,
        # not with the print. Then vertices are split at sharp edges so interpolated normals are smooth
        # on curves and crisp at edges.
        if max_edge_share > 0:
            vertices, faces = trimesh.remesh.subdivide_to_size(
                mesh.vertices, mesh.faces, max_edge_share * float(np.linalg.norm(mesh.extents)))
            mesh = trimesh.Trimesh(vertices, faces, process=False)
        shading = trimesh.graph.smooth_shade(mesh, angle=np.radians(35.0))
        self.vertices = np.asarray(shading.vertices, np.float64)
        self.faces = np.asarray(shading.faces, np.int64)
        self.vertex_normals = np.asarray(shading.vertex_normals, np.float64)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(self.vertices.astype(np.float32)),
                                 o3d.core.Tensor(self.faces.astype(np.uint32)))
        self.corners = trimesh.bounds.corners(mesh.bounds)
        self.radius = float(np.linalg.norm(mesh.extents)) / 2  # a sphere about the bounding-box centre
        self.centre = mesh.bounds.mean(axis=0)

    def may_block(self, ob_in_cam: np.ndarray, points_cam: np.ndarray, towards_light: np.ndarray) -> np.ndarray:
        """[N] bool: the ray from each point toward the light passes the mesh's bounding sphere (a cheap
        superset of :meth:`blocks`)."""
        w = ob_in_cam[:3, :3] @ self.centre + ob_in_cam[:3, 3] - points_cam
        along = w @ towards_light
        return (along > 0) & ((w * w).sum(axis=1) - along ** 2 < self.radius ** 2)

    def cast(self, ob_in_cam: np.ndarray, rays_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera rays [N, 3] (z = 1) -> (t [N], the camera z of the hit, inf for a miss; object-frame
        points [N, 3]; object-frame unit normals [N, 3]); points and normals are valid where t is finite."""
        rot, trans = ob_in_cam[:3, :3], ob_in_cam[:3, 3]
        dirs_obj = rays_cam @ rot  # R^T d, so the t of a hit is its camera z (rays have z = 1)
        origin_obj = -rot.T @ trans
        query = np.concatenate([np.broadcast_to(origin_obj, dirs_obj.shape), dirs_obj], axis=1)
        result = self.scene.cast_rays(o3d.core.Tensor(query.astype(np.float32)))
        t_hit = result["t_hit"].numpy().astype(np.float64)
        hit = np.isfinite(t_hit)
        points = np.zeros_like(dirs_obj)
        normals = np.zeros_like(dirs_obj)
        if np.any(hit):
            tri = self.faces[result["primitive_ids"].numpy()[hit].astype(np.int64)]
            bary_uv = result["primitive_uvs"].numpy()[hit].astype(np.float64)
            weights = np.column_stack([1.0 - bary_uv.sum(axis=1), bary_uv])
            points[hit] = origin_obj + dirs_obj[hit] * t_hit[hit, None]
            n = np.einsum("nk,nkd->nd", weights, self.vertex_normals[tri])
            normals[hit] = n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-12)
        return t_hit, points, normals

    def blocks(self, ob_in_cam: np.ndarray, points_cam: np.ndarray, towards_light: np.ndarray) -> np.ndarray:
        """[N] bool: the segment from each camera-frame point toward the (infinitely far) light hits the mesh."""
        rot, trans = ob_in_cam[:3, :3], ob_in_cam[:3, 3]
        origins = (points_cam - trans) @ rot
        dirs = np.broadcast_to(towards_light @ rot, origins.shape)
        query = np.concatenate([origins, dirs], axis=1).astype(np.float32)
        t_hit = self.scene.cast_rays(o3d.core.Tensor(query))["t_hit"].numpy()
        return np.isfinite(t_hit)

    def rectangle(self, ob_in_cam: np.ndarray, K: np.ndarray, width: int, height: int
                  ) -> tuple[int, int, int, int] | None:
        """Pixel rectangle (u0, v0, u1, v1), end-exclusive, that holds the mesh's projection."""
        corners = self.corners @ ob_in_cam[:3, :3].T + ob_in_cam[:3, 3]
        if np.any(corners[:, 2] <= 1e-3):
            return 0, 0, width, height
        uv = corners[:, :2] / corners[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 2
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 3
        u0, v0 = max(u0, 0), max(v0, 0)
        u1, v1 = min(u1, width), min(v1, height)
        return None if u0 >= u1 or v0 >= v1 else (u0, v0, u1, v1)


class RaycastRenderer:
    """Renders one ``SynthObject`` with camera intrinsics ``K`` [3, 3] at ``width`` x ``height``.

    ``table``: an optional support surface (``gtr.synth.scene.Table``) drawn in front of the wall where
    it is nearer; ``occluder``: an optional moving occluder (``gtr.synth.scene.HandOccluder``) with
    ``mesh``, ``albedo`` and ``pose(index)``. ``shading_edge_share``: long triangles are cut to this share
    of each mesh's diagonal before its shading normals are interpolated (0 keeps the mesh as it is).
    """

    def __init__(self, obj: SynthObject, K: np.ndarray, width: int, height: int, wall: Wall | None,
                 lighting: Lighting = Lighting(), table=None, occluder=None, shading_edge_share: float = 0.0):
        self.obj = obj
        self.K = np.asarray(K, np.float64)
        self.width, self.height = width, height
        self.lighting = lighting
        self.caster = _Caster(obj.mesh, shading_edge_share)
        self.occluder = occluder
        self.occluder_caster = _Caster(occluder.mesh, shading_edge_share) if occluder is not None else None
        u, v = pixel_grid(height, width)
        self.rays_cam = np.stack([(u - self.K[0, 2]) / self.K[0, 0], (v - self.K[1, 2]) / self.K[1, 1],
                                  np.ones_like(u)], axis=-1)
        self.background_rgb = np.zeros((height, width, 3), np.float32)
        self.background_depth = np.full((height, width), np.inf, np.float32)
        self.background_lit = np.zeros((height, width, 3), np.float32)  # the direct-light share (shadowable)
        for surface in (wall, table):
            if surface is None:
                continue
            colour, depth = surface.render(self.rays_cam)
            nearer = depth < self.background_depth
            self.background_rgb[nearer] = colour[nearer]
            self.background_depth[nearer] = depth[nearer]
            if lighting.shadows and hasattr(surface, "normal"):
                # Surfaces lit by ambient + diffuse; the diffuse part is what a shadow removes.
                lambert = max(float(surface.normal @ lighting.direction()), 0.0)
                share = lighting.diffuse * lambert / (lighting.ambient + lighting.diffuse * lambert)
                self.background_lit[nearer] = colour[nearer] * share

        self._background_finite = np.isfinite(self.background_depth)
        self._background_points = (self.rays_cam * np.where(self._background_finite, self.background_depth,
                                                            0.0)[..., None])[self._background_finite]

    def render(self, ob_in_cam: np.ndarray, index: int = 0) -> RenderedFrame:
        """Render the object at ``ob_in_cam`` (4x4, object-in-camera) over the background; ``index`` is the
        frame number, which sets the occluder's pose."""
        rgb = self.background_rgb.copy()
        depth = self.background_depth.copy()
        mask = np.zeros((self.height, self.width), bool)
        occluder = np.zeros((self.height, self.width), bool)
        hand_pose = self.occluder.pose(index) if self.occluder is not None else None
        if self.lighting.shadows:
            self._shadow_background(ob_in_cam, hand_pose, rgb)
        rect = self.caster.rectangle(ob_in_cam, self.K, self.width, self.height)
        if rect is not None:
            self._render_mesh(self.caster, self.obj.albedo, ob_in_cam, rect, rgb, depth, mask, hand_pose, ob_in_cam)
        if hand_pose is not None:
            rect = self.occluder_caster.rectangle(hand_pose, self.K, self.width, self.height)
            if rect is not None:
                self._render_mesh(self.occluder_caster, self.occluder.albedo, hand_pose, rect, rgb, depth,
                                  occluder, hand_pose, ob_in_cam)
            mask &= ~occluder
        depth[~np.isfinite(depth)] = 0.0
        return RenderedFrame(rgb, depth, mask, occluder)

    def _in_shadow(self, points_cam: np.ndarray, ob_in_cam: np.ndarray, hand_pose: np.ndarray | None,
                   offset_m: float = 0.0015) -> np.ndarray:
        """[N] bool: camera-frame points that see no direct light (the object or the occluder is in the way)."""
        light = self.lighting.direction()
        start = points_cam + offset_m * light
        shadow = np.zeros(len(points_cam), bool)
        for caster, pose in ((self.caster, ob_in_cam), (self.occluder_caster, hand_pose)):
            if pose is None:
                continue
            near = np.flatnonzero(caster.may_block(pose, start, light) & ~shadow)
            if len(near):
                shadow[near] = caster.blocks(pose, start[near], light)
        return shadow

    def _shadow_background(self, ob_in_cam: np.ndarray, hand_pose: np.ndarray | None, rgb: np.ndarray) -> None:
        shadow = np.zeros(self.background_depth.shape, bool)
        shadow[self._background_finite] = self._in_shadow(self._background_points, ob_in_cam, hand_pose,
                                                          offset_m=0.002)
        rgb[shadow] -= self.background_lit[shadow]

    def _render_mesh(self, caster: _Caster, albedo_fn, pose: np.ndarray, rect: tuple[int, int, int, int],
                     rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray, hand_pose: np.ndarray | None,
                     ob_in_cam: np.ndarray) -> None:
        u0, v0, u1, v1 = rect
        window = (slice(v0, v1), slice(u0, u1))
        rays = self.rays_cam[window].reshape(-1, 3)
        t_hit, points_obj, normals_obj = caster.cast(pose, rays)
        hit = np.isfinite(t_hit) & (t_hit < depth[window].ravel())
        if not np.any(hit):
            return
        points_obj, normals_obj = points_obj[hit], normals_obj[hit]
        albedo = albedo_fn(points_obj, normals_obj)
        rot = pose[:3, :3]
        light = self.lighting.direction()
        normals_cam = normals_obj @ rot.T
        lambert = np.clip(normals_cam @ light, 0.0, None)
        if self.lighting.shadows:
            points_cam = points_obj @ rot.T + pose[:3, 3]
            lambert = np.where(self._in_shadow(points_cam, ob_in_cam, hand_pose), 0.0, lambert)
        shade = self.lighting.ambient + self.lighting.diffuse * lambert
        colour = albedo * shade[:, None]
        specular = float(getattr(self.obj, "specular", 0.0)) if caster is self.caster else 0.0
        if specular > 0:
            # Blinn–Phong lobe, white: a highlight fixed to the light and camera, not to the print.
            points_cam = points_obj @ rot.T + pose[:3, 3]
            view = -points_cam / np.linalg.norm(points_cam, axis=1, keepdims=True)
            half = view + light
            half /= np.linalg.norm(half, axis=1, keepdims=True)
            lobe = np.clip((normals_cam * half).sum(axis=1), 0.0, None) ** float(self.obj.shininess)
            colour = colour + (specular * lobe * (lambert > 0))[:, None]
        colour = np.clip(colour, 0.0, 1.0)

        win_rgb = rgb[window].reshape(-1, 3)
        win_depth = depth[window].ravel()
        win_mask = mask[window].ravel()
        win_rgb[hit] = colour
        win_depth[hit] = t_hit[hit]
        win_mask[hit] = True
        rgb[window] = win_rgb.reshape(rgb[window].shape)
        depth[window] = win_depth.reshape(depth[window].shape)
        mask[window] = win_mask.reshape(mask[window].shape)
