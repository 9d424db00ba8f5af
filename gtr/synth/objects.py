"""Procedural objects of the six benchmark classes, plus real YCB meshes.

Every object is a watertight mesh in its own frame (metres, origin at the bounding-box centre,
z = the object's up / symmetry axis) with an albedo function of object-frame position and normal.

| class  | appearance | geometry | notes                                               |
|--------|------------|----------|-----------------------------------------------------|
| box    | high       | low      | printed cuboid (cracker-box size)                   |
| can    | medium     | low      | axis-symmetric; stripes + rims + one logo patch      |
| bottle | high       | low      | axis-symmetric (oil bottle); full printed label      |
| spray  | medium     | medium   | revolved body + off-axis nozzle                      |
| drill  | medium     | medium   | union of body, chuck, handle, battery                |
| dino   | low        | high     | smooth union of ellipsoids and capsules, plain colour |
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Callable

import manifold3d
import numpy as np
import trimesh
import trimesh.exchange.obj

from gtr.geometry import rotation_about
from gtr.synth import textures as tx

Albedo = Callable[[np.ndarray, np.ndarray], np.ndarray]

PROCEDURAL_OBJECTS = ("box", "can", "bottle", "spray", "drill", "dino")
YCB_OBJECTS = ("CrackerBox", "MustardBottle", "PottedMeatCan", "PowerDrill", "TomatoSoupCan")
TEXTURE_SIZE = 1024


@dataclass
class SynthObject:
    """A renderable object: ``mesh`` in the object frame (metres) and ``albedo(points, normals) -> [N, 3]``."""

    name: str
    mesh: trimesh.Trimesh
    albedo: Albedo
    axis_symmetric: bool
    appearance: str
    geometry: str
    specular: float = 0.0        # Blinn–Phong lobe strength (0 = matte)
    shininess: float = 30.0      # ... and exponent
    print_family: str = "classic"  # the print (``gtr.synth.prints``) or "classic" for the fixed per-class print
    shape: dict | None = None    # drawn shape parameters (randomised objects)

    def vertex_colours(self) -> np.ndarray:
        """[V, 4] uint8 RGBA albedo at the mesh vertices (for the GT mesh file)."""
        rgb = self.albedo(np.asarray(self.mesh.vertices), np.asarray(self.mesh.vertex_normals))
        rgba = np.concatenate([np.clip(rgb, 0, 1) * 255, np.full((len(rgb), 1), 255.0)], axis=1)
        return rgba.astype(np.uint8)


def _to_trimesh(solid: manifold3d.Manifold) -> trimesh.Trimesh:
    data = solid.to_mesh()
    mesh = trimesh.Trimesh(vertices=np.asarray(data.vert_properties)[:, :3], faces=np.asarray(data.tri_verts),
                           process=False)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    return mesh


def _revolved(profile: list[tuple[float, float]], segments: int = 128) -> manifold3d.Manifold:
    """Solid of revolution about z of a (radius, z) outline (counter-clockwise)."""
    return manifold3d.Manifold.revolve(manifold3d.CrossSection([profile]), segments)


def _box(size: tuple[float, float, float], centre: tuple[float, float, float],
         rotation: np.ndarray | None = None) -> manifold3d.Manifold:
    solid = manifold3d.Manifold.cube(size, center=True)
    if rotation is not None:
        affine = np.zeros((3, 4))
        affine[:, :3] = rotation
        solid = solid.transform(affine)
    return solid.translate(centre)


def _cylinder_x(radius: float, x0: float, x1: float, z: float, segments: int = 96) -> manifold3d.Manifold:
    solid = manifold3d.Manifold.cylinder(x1 - x0, radius, radius, segments)  # along +z from 0
    affine = np.zeros((3, 4))
    affine[:, :3] = rotation_about([0, 1, 0], math.pi / 2)
    return solid.transform(affine).translate((x0, 0.0, z))


def _union(parts: list[manifold3d.Manifold]) -> manifold3d.Manifold:
    return manifold3d.Manifold.batch_boolean(parts, manifold3d.OpType.Add)


def _is_side(normals: np.ndarray) -> np.ndarray:
    return np.abs(normals[:, 2]) < 0.7


# --------------------------------------------------------------------------------------- objects
def make_box(rng: np.random.Generator) -> SynthObject:
    mesh = trimesh.creation.box(extents=(0.16, 0.06, 0.21))
    texture = tx.print_texture(TEXTURE_SIZE, rng, n_shapes=160, n_words=40)

    def albedo(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        u, v = tx.planar_uv(points, normals, metres_per_period=0.25)
        return tx.sample(texture, u, v)

    return SynthObject("box", mesh, albedo, False, "high", "low")


def make_can(rng: np.random.Generator) -> SynthObject:
    profile = [(0.0, -0.05), (0.030, -0.05), (0.0335, -0.048), (0.0335, -0.044), (0.033, -0.043),
               (0.033, 0.043), (0.0335, 0.044), (0.0335, 0.048), (0.030, 0.05), (0.0, 0.05)]
    mesh = _to_trimesh(_revolved(profile))
    stripes = tx.stripes_texture(256, rng, n_bands=7)
    logo = tx.print_texture(512, rng, n_shapes=25, n_words=6, base=(0.95, 0.93, 0.85))

    def albedo(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        u, v = tx.cylindrical_uv(points, metres_per_period_v=0.1)
        colour = tx.sample(stripes, np.zeros_like(v), v + 0.5)
        in_logo = (u > 0.05) & (u < 0.32) & (np.abs(points[:, 2]) < 0.03)
        logo_u = (u - 0.05) / 0.27
        logo_v = (points[:, 2] + 0.03) / 0.06
        colour[in_logo] = tx.sample(logo, logo_u[in_logo], logo_v[in_logo])
        caps = ~_is_side(normals)
        radius = np.hypot(points[:, 0], points[:, 1])
        colour[caps] = (0.75 + 0.1 * np.cos(radius[caps] * 900.0))[:, None] * np.array([0.9, 0.9, 0.92])
        return colour

    return SynthObject("can", mesh, albedo, True, "medium", "low")


def make_bottle(rng: np.random.Generator) -> SynthObject:
    profile = [(0.0, -0.095), (0.034, -0.095), (0.036, -0.092), (0.036, 0.03), (0.030, 0.05),
               (0.016, 0.065), (0.014, 0.07), (0.014, 0.077), (0.0165, 0.078), (0.0165, 0.095), (0.0, 0.095)]
    mesh = _to_trimesh(_revolved(profile))
    label = tx.print_texture(TEXTURE_SIZE, rng, n_shapes=200, n_words=45)

    def albedo(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        u, v = tx.cylindrical_uv(points, metres_per_period_v=0.226)
        colour = np.empty((len(points), 3), np.float32)
        colour[:] = (0.85, 0.7, 0.15)  # the oil seen through the plastic
        in_label = (points[:, 2] > -0.085) & (points[:, 2] < 0.025)
        colour[in_label] = tx.sample(label, u[in_label], v[in_label])
        colour[points[:, 2] > 0.077] = (0.75, 0.1, 0.1)  # cap
        return colour

    return SynthObject("bottle", mesh, albedo, True, "high", "low")


def make_spray(rng: np.random.Generator) -> SynthObject:
    profile = [(0.0, -0.09), (0.03, -0.09), (0.03, 0.045), (0.027, 0.055), (0.02, 0.06),
               (0.02, 0.07), (0.017, 0.07), (0.017, 0.09), (0.0, 0.09)]
    body = _revolved(profile)
    nozzle = _box((0.035, 0.014, 0.014), (0.018, 0.0, 0.081))
    hood = _box((0.02, 0.03, 0.012), (-0.008, 0.0, 0.094), rotation_about([0, 1, 0], 0.3))
    mesh = _to_trimesh(_union([body, nozzle, hood]))
    label = tx.print_texture(TEXTURE_SIZE, rng, n_shapes=130, n_words=28, base=(0.2, 0.45, 0.8))

    def albedo(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        u, v = tx.cylindrical_uv(points, metres_per_period_v=0.188)
        colour = np.empty((len(points), 3), np.float32)
        colour[:] = (0.2, 0.45, 0.8)
        in_label = (points[:, 2] > -0.07) & (points[:, 2] < 0.03)  # a label all around, medium density
        colour[in_label] = tx.sample(label, u[in_label], v[in_label])
        colour[points[:, 2] > 0.055] = (0.92, 0.92, 0.9)
        colour[(points[:, 2] > 0.075) & (np.abs(points[:, 1]) < 0.0075) & (points[:, 0] > 0.015)] = (0.1, 0.1, 0.1)
        return colour

    return SynthObject("spray", mesh, albedo, False, "medium", "medium")


def make_drill(rng: np.random.Generator) -> SynthObject:
    parts = [
        _cylinder_x(0.03, -0.09, 0.05, 0.06),
        _cylinder_x(0.018, 0.05, 0.095, 0.06),
        _box((0.035, 0.045, 0.12), (-0.025, 0.0, -0.005), rotation_about([0, 1, 0], -0.26)),
        _box((0.09, 0.075, 0.035), (-0.015, 0.0, -0.075)),
    ]
    mesh = _to_trimesh(_union(parts))
    decals = tx.print_texture(512, rng, n_shapes=35, n_words=10, base=(0.95, 0.75, 0.1))

    def albedo(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        u, v = tx.planar_uv(points, normals, metres_per_period=0.12)
        colour = tx.sample(decals, u, v)
        z = points[:, 2]
        colour[z < -0.055] = (0.12, 0.12, 0.13)  # battery
        colour[points[:, 0] > 0.065] = (0.3, 0.3, 0.32)  # chuck
        return colour

    return SynthObject("drill", mesh, albedo, False, "medium", "medium")


def _sphere(centre: tuple[float, float, float], radii: tuple[float, float, float]) -> manifold3d.Manifold:
    """Ellipsoid with semi-axes ``radii`` (metres) at ``centre``."""
    return manifold3d.Manifold.sphere(1.0, 48).scale(radii).translate(centre)


def _capsule(a: tuple[float, float, float], b: tuple[float, float, float], radius_a: float,
             radius_b: float) -> manifold3d.Manifold:
    """Rounded cone from ``a`` (radius_a) to ``b`` (radius_b): the convex hull of two spheres."""
    return manifold3d.Manifold.batch_hull([_sphere(a, (radius_a,) * 3), _sphere(b, (radius_b,) * 3)])


@lru_cache(maxsize=1)
def _dino_mesh() -> trimesh.Trimesh:
    """A stylised dinosaur: union of ellipsoids and rounded cones, with a row of back plates."""
    parts = [
        _sphere((0.0, 0.0, 0.0), (0.062, 0.036, 0.034)),                       # body
        _sphere((0.088, 0.0, 0.072), (0.026, 0.015, 0.016)),                   # head
        _sphere((0.104, 0.0, 0.064), (0.014, 0.011, 0.009)),                   # snout
        _capsule((0.045, 0.0, 0.012), (0.078, 0.0, 0.062), 0.018, 0.012),     # neck
        _capsule((-0.05, 0.0, 0.004), (-0.105, 0.004, 0.02), 0.02, 0.009),    # tail
        _capsule((-0.105, 0.004, 0.02), (-0.14, 0.014, 0.045), 0.009, 0.004),  # tail tip
    ]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(_capsule((0.03 * sx, 0.021 * sy, -0.012), (0.036 * sx, 0.026 * sy, -0.06), 0.013, 0.01))
            parts.append(_sphere((0.04 * sx, 0.027 * sy, -0.065), (0.015, 0.011, 0.006)))  # feet
    for i, x in enumerate(np.linspace(-0.06, 0.05, 7)):
        height = 0.012 + 0.006 * math.sin(i)
        parts.append(_capsule((float(x), 0.0, 0.026), (float(x) - 0.004, 0.0, 0.032 + height), 0.008, 0.002))
    return _to_trimesh(_union(parts).scale((0.8, 0.8, 0.8)))


def make_dino(rng: np.random.Generator) -> SynthObject:
    mesh = _dino_mesh().copy()
    mottle = tx.smooth_noise(256, rng, 64.0)

    def albedo(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        u, v = tx.planar_uv(points, normals, metres_per_period=0.3)
        shade = 0.92 + 0.08 * tx.sample(mottle, u, v)[:, :1]
        return shade * np.array([0.35, 0.6, 0.3], np.float32)

    return SynthObject("dino", mesh, albedo, False, "low", "high")


def load_ycb_mesh(name: str, data_dir: str | Path) -> trimesh.Trimesh:
    """A real scanned YCB mesh (geometry only), centred on its bounding box, metres."""
    path = Path(data_dir) / name / "mesh.obj"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: YCB mesh not found (set synth.ycb_dir to the folder holding {name}/)")
    with open(path) as handle:  # geometry only: colour comes from position, not the (absent) texture
        parts = trimesh.exchange.obj.load_obj(handle, skip_materials=True)["geometry"].values()
    mesh = trimesh.util.concatenate([trimesh.Trimesh(p["vertices"], p["faces"]) for p in parts])
    mesh.merge_vertices()
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    return mesh


def make_ycb(name: str, rng: np.random.Generator, data_dir: str | Path) -> SynthObject:
    """A real scanned YCB mesh with a procedural print keyed on position (its textures are not shipped)."""
    mesh = load_ycb_mesh(name, data_dir)
    texture = tx.print_texture(TEXTURE_SIZE, rng, n_shapes=80, n_words=20)

    def albedo(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        u, v = tx.planar_uv(points, normals, metres_per_period=0.2)
        return tx.sample(texture, u, v)

    symmetric = name in ("TomatoSoupCan",)
    return SynthObject(name, mesh, albedo, symmetric, "medium", "medium")


_BUILDERS = {"box": make_box, "can": make_can, "bottle": make_bottle, "spray": make_spray,
             "drill": make_drill, "dino": make_dino}


def make_object(name: str, seed: int = 0, ycb_dir: str | Path | None = None) -> SynthObject:
    """Build an object by class name (``box``, ``can``, ...) or YCB name (``ycb:MustardBottle``)."""
    rng = np.random.default_rng(seed)
    if name.startswith("ycb:"):
        if ycb_dir is None:
            raise ValueError("a YCB object needs ycb_dir (the folder of ../shared/data/ycb)")
        return make_ycb(name[4:], rng, ycb_dir)
    if name not in _BUILDERS:
        known = ", ".join(PROCEDURAL_OBJECTS + tuple(f"ycb:{n}" for n in YCB_OBJECTS))
        raise ValueError(f"unknown object {name!r}; choose one of {known}")
    return _BUILDERS[name](rng)
