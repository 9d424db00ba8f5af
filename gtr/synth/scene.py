"""Randomised scenes for ``SynthSpec.variety = random``: light, support surface, occluding hand.

Drawn per seed: the light direction (camera frame, from above and in front, so cast shadows fall on
the table and the wall and the object shadows itself) and the ambient share; a textured support
surface (wood grain with a dark turntable mat under the object) in the turntable's plane just below
the lowest point the object reaches; and, with ``occluder = hand``, a skin-coloured hand (palm, four
fingers, thumb) that sweeps twice across the object between it and the camera, covering up to about
70 % of its silhouette. Camera frame: OpenCV, metres.
"""

from __future__ import annotations

import numpy as np
import trimesh

from gtr.geometry import make_pose, rotation_about
from gtr.synth import objects as ob
from gtr.synth import textures as tx
from gtr.synth.render import Lighting

OCCLUDERS = ("none", "hand")


def draw_lighting(rng: np.random.Generator) -> Lighting:
    """A directional light from above and in front (camera frame), ambient share 0.15–0.5, shadows on."""
    azimuth = rng.uniform(-1.0, 1.0)
    elevation = rng.uniform(0.35, 1.1)
    towards = np.array([np.sin(azimuth) * np.cos(elevation), -np.sin(elevation), -np.cos(azimuth) * np.cos(elevation)])
    ambient = float(rng.uniform(0.15, 0.5))
    return Lighting(towards_light=tuple(float(c) for c in towards), ambient=ambient,
                    diffuse=float(1.1 - ambient + rng.uniform(-0.1, 0.1)), shadows=True)


class Table:
    """A textured plane ``normal . x = offset`` (camera frame, ``normal`` = the turntable's up axis)
    with a dark round mat of ``mat_radius_m`` around ``mat_centre`` (camera frame)."""

    def __init__(self, rng: np.random.Generator, up_cam: np.ndarray, offset: float, mat_centre: np.ndarray,
                 mat_radius_m: float = 0.14):
        self.normal = np.asarray(up_cam, np.float64) / np.linalg.norm(up_cam)
        self.offset = float(offset)
        self.mat_centre = np.asarray(mat_centre, np.float64)
        self.mat_radius_m = mat_radius_m
        self.axis_u = np.array([1.0, 0.0, 0.0]) - self.normal[0] * self.normal
        self.axis_u /= np.linalg.norm(self.axis_u)
        self.axis_v = np.cross(self.normal, self.axis_u)
        wood = np.asarray(tx._random_colour(rng, saturated=False), np.float32) * 0.4 + \
            np.array([0.45, 0.3, 0.18], np.float32) * 0.6
        grain = tx.smooth_noise(512, rng, 24.0)
        streaks = 0.5 + 0.5 * np.sin(np.linspace(0, 60 * np.pi, 512))[None, :, None] * (0.6 + 0.4 * grain)
        self.texture = np.clip(wood * (0.75 + 0.35 * streaks), 0, 1).astype(np.float32)
        self.mat = np.asarray(tx._random_colour(rng, saturated=False), np.float32) * 0.18
        self.mat_texture = np.clip(self.mat * (0.85 + 0.3 * tx.smooth_noise(256, rng, 16.0)), 0, 1)

    def render(self, rays_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Colour [H, W, 3] and depth [H, W] (inf where a ray misses, i.e. above the horizon)."""
        denom = rays_cam @ self.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(denom < -1e-6, self.offset / denom, np.inf)
        depth = np.where(depth > 0, depth, np.inf)
        points = rays_cam * np.where(np.isfinite(depth), depth, 0.0)[..., None]
        rel = points - self.mat_centre
        u = (rel @ self.axis_u).ravel()
        v = (rel @ self.axis_v).ravel()
        colour = tx.sample(self.texture, u / 0.6, v / 0.6).reshape(rays_cam.shape)
        on_mat = (np.hypot(u, v) < self.mat_radius_m).reshape(depth.shape)
        mat = tx.sample(self.mat_texture, u / 0.3, v / 0.3).reshape(rays_cam.shape)
        colour[on_mat] = mat[on_mat]
        return colour.astype(np.float32), depth.astype(np.float32)


def support_table(rng: np.random.Generator, mesh: trimesh.Trimesh, poses: np.ndarray, up_cam: np.ndarray,
                  clearance_m: float = 0.004) -> Table:
    """A table just under the lowest point the object reaches over ``poses`` [N, 4, 4] (ob_in_cam)."""
    vertices = np.asarray(mesh.convex_hull.vertices)
    up = np.asarray(up_cam, np.float64) / np.linalg.norm(up_cam)
    lowest = min(float(np.min((vertices @ pose[:3, :3].T + pose[:3, 3]) @ up)) for pose in poses)
    offset = lowest - clearance_m
    centre = poses[0][:3, 3]
    foot = centre - (centre @ up - offset) * up
    return Table(rng, up, offset, foot)


class HandOccluder:
    """A hand that sweeps across in front of the object (camera frame poses, ``pose(index)``)."""

    def __init__(self, rng: np.random.Generator, object_poses: np.ndarray, object_radius_m: float):
        parts = [ob._sphere((0.0, 0.0, 0.0), (0.042, 0.016, 0.05))]  # palm: x across, y thickness, z length
        for k, x in enumerate(np.linspace(-0.03, 0.03, 4)):
            length = (0.07, 0.08, 0.075, 0.06)[k]
            parts.append(ob._capsule((float(x), 0.0, 0.035), (float(x) * 1.1, 0.004, 0.035 + length), 0.009, 0.008))
        parts.append(ob._capsule((-0.038, 0.0, -0.01), (-0.075, 0.008, 0.03), 0.011, 0.009))  # thumb
        self.mesh = ob._to_trimesh(ob._union(parts))
        skin = np.array([0.92, 0.72, 0.58]) * rng.uniform(0.45, 1.0) + rng.uniform(-0.03, 0.03, 3)
        self.skin = np.clip(skin, 0.05, 1.0).astype(np.float32)
        self.mottle = tx.smooth_noise(128, rng, 12.0)
        n = len(object_poses)
        self.n = n
        self.centres = object_poses[:, :3, 3]
        self.depth_fraction = rng.uniform(0.6, 0.75)  # the hand's distance as a share of the object's
        self.amplitude = rng.uniform(1.3, 1.8) * object_radius_m
        # The palm sits beside the silhouette (above or below it) and the fingers reach across it.
        self.below = bool(rng.random() < 0.5)
        self.height = (1.0 if self.below else -1.0) * rng.uniform(0.9, 1.3) * object_radius_m
        self.phase = rng.uniform(0, 2 * np.pi)
        self.roll = rng.uniform(-0.4, 0.4)

    def albedo(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        u, v = tx.planar_uv(points, normals, metres_per_period=0.1)
        return (self.skin * (0.9 + 0.15 * tx.sample(self.mottle, u, v)[:, :1])).astype(np.float32)

    def pose(self, index: int) -> np.ndarray:
        """4x4 hand-in-camera pose at frame ``index``: two sweeps across the line of sight to the object."""
        t = index / max(self.n - 1, 1)
        centre = self.centres[index] * self.depth_fraction
        scale = self.depth_fraction
        x = self.amplitude * scale * np.cos(2 * np.pi * 2 * t + self.phase)
        offset = np.array([x, self.height * scale, 0.0])
        # Fingers toward the silhouette (camera -y is up), palm facing the camera.
        rot = rotation_about([1, 0, 0], np.pi / 2 if self.below else -np.pi / 2)
        rot = rotation_about([0, 0, 1], self.roll + 0.3 * np.sin(2 * np.pi * t)) @ rot
        return make_pose(rot, centre + offset)
