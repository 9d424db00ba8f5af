"""Randomised objects of the six classes (``SynthSpec.variety = random``): shape and print drawn per seed.

Each class keeps its character (a cuboid, an axis-symmetric can or bottle, a revolved spray can with
an off-axis nozzle, a drill of body + chuck + slanted handle + battery, a smooth toy) while its shape
parameters (aspect ratios, radii, handle angle, part sizes) and its print (``gtr.synth.prints``
families; matte or glossy) are drawn from the seed. Real YCB meshes get a random print the same way.
Every mesh is watertight, in its own frame (metres, bounding-box centre at the origin, z up).
"""

from __future__ import annotations

import math
import zlib
from pathlib import Path

import cv2
import numpy as np

from gtr.geometry import rotation_about
from gtr.synth import objects as ob
from gtr.synth import textures as tx
from gtr.synth.prints import PRINT_FAMILIES, draw_print

TEXTURE_SIZE = 1024
# Toys are plain by class. An axis-symmetric object with nothing printed has an unobservable spin (no
# tracker can see it turn), so cans and bottles draw every family but plain; the other classes draw any.
_SYMMETRIC_FAMILIES = {"sparse_marks": 1.0, "stripes": 1.0, "text": 1.0, "busy": 1.0}
_FAMILY_WEIGHTS = {"dino": {"plain": 0.6, "sparse_marks": 0.4}, "can": _SYMMETRIC_FAMILIES,
                   "bottle": _SYMMETRIC_FAMILIES, "TomatoSoupCan": _SYMMETRIC_FAMILIES}


def _family(name: str, rng: np.random.Generator) -> str:
    weights = _FAMILY_WEIGHTS.get(name)
    if weights is None:
        return PRINT_FAMILIES[int(rng.integers(len(PRINT_FAMILIES)))]
    families = list(weights)
    return families[int(rng.choice(len(families), p=np.asarray(list(weights.values())) / sum(weights.values())))]


def _material(rng: np.random.Generator) -> tuple[float, float]:
    """(specular, shininess): matte 60 %, glossy 40 %."""
    if rng.random() < 0.6:
        return 0.0, 30.0
    return float(rng.uniform(0.2, 0.5)), float(rng.uniform(15.0, 60.0))


def prefilter(texture: np.ndarray, period_u_m: float, period_v_m: float, footprint_m: float | None) -> np.ndarray:
    """The texture blurred to the camera's pixel footprint (``footprint_m`` metres per pixel on the object),
    as a camera's pixel integrates the print: without it, thin marks alias into dashed patterns fixed
    to the pixel grid — appearance that does not move with the object. None = unfiltered."""
    if not footprint_m:
        return texture
    size_v, size_u = texture.shape[:2]
    sigma_u = 0.5 * footprint_m / (period_u_m / size_u)
    sigma_v = 0.5 * footprint_m / (period_v_m / size_v)
    if max(sigma_u, sigma_v) < 0.3:
        return texture
    pad_v, pad_u = int(np.ceil(3 * sigma_v)) + 1, int(np.ceil(3 * sigma_u)) + 1
    padded = np.pad(texture, ((pad_v, pad_v), (pad_u, pad_u), (0, 0)), mode="wrap")  # the print tiles
    blurred = cv2.GaussianBlur(padded, (0, 0), sigmaX=max(sigma_u, 0.01), sigmaY=max(sigma_v, 0.01))
    return np.ascontiguousarray(blurred[pad_v:pad_v + size_v, pad_u:pad_u + size_u])


def _cylinder_albedo(texture: np.ndarray, radius: float, cap_colour, body_colour, label: tuple[float, float],
                     footprint_m: float | None, u_offset: float, top: tuple[float, tuple] | None = None):
    """Cylindrical label between heights label[0]..label[1] (u = angle + ``u_offset``), flat caps and body
    elsewhere; ``top`` = (height, colour): everything above that height in that colour (a cap, a nozzle)."""
    texture = prefilter(texture, 2 * np.pi * radius, label[1] - label[0], footprint_m)

    def albedo(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        u, _ = tx.cylindrical_uv(points, 1.0)
        u = u + u_offset
        v = (points[:, 2] - label[0]) / (label[1] - label[0])
        colour = np.empty((len(points), 3), np.float32)
        colour[:] = body_colour
        inside = (points[:, 2] >= label[0]) & (points[:, 2] <= label[1]) & ob._is_side(normals)
        colour[inside] = tx.sample(texture, u[inside], np.clip(v[inside], 0.001, 0.999))
        caps = ~ob._is_side(normals)
        colour[caps] = cap_colour
        if top is not None:
            colour[points[:, 2] > top[0]] = top[1]
        return colour
    return albedo


def _planar_albedo(texture: np.ndarray, period_m: float, footprint_m: float | None):
    texture = prefilter(texture, period_m, period_m, footprint_m)

    def albedo(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        u, v = tx.planar_uv(points, normals, metres_per_period=period_m)
        return tx.sample(texture, u, v)
    return albedo


def random_box(rng: np.random.Generator, texture: np.ndarray, footprint_m: float | None,
               u_offset: float = 0.0) -> tuple:
    extents = (rng.uniform(0.07, 0.2), rng.uniform(0.04, 0.1), rng.uniform(0.1, 0.25))
    mesh = ob.trimesh.creation.box(extents=extents)
    shape = {"extents_m": [round(float(e), 4) for e in extents]}
    return mesh, _planar_albedo(texture, 1.2 * max(extents), footprint_m), False, "low", shape


def random_can(rng: np.random.Generator, texture: np.ndarray, footprint_m: float | None,
               u_offset: float = 0.0) -> tuple:
    r, hh = rng.uniform(0.026, 0.045), rng.uniform(0.035, 0.07)
    rim = rng.uniform(0.002, 0.004)
    profile = [(0.0, -hh), (r - rim, -hh), (r + 0.0005, -hh + 0.4 * rim), (r + 0.0005, -hh + 1.5 * rim),
               (r, -hh + 1.8 * rim), (r, hh - 1.8 * rim), (r + 0.0005, hh - 1.5 * rim),
               (r + 0.0005, hh - 0.4 * rim), (r - rim, hh), (0.0, hh)]
    mesh = ob._to_trimesh(ob._revolved(profile))
    metal = (0.78, 0.78, 0.8)
    albedo = _cylinder_albedo(texture, r, metal, metal, (-hh + 2 * rim, hh - 2 * rim), footprint_m, u_offset)
    return mesh, albedo, True, "low", {"radius_m": round(float(r), 4), "height_m": round(float(2 * hh), 4)}


def random_bottle(rng: np.random.Generator, texture: np.ndarray, footprint_m: float | None,
                  u_offset: float = 0.0) -> tuple:
    r, height = rng.uniform(0.028, 0.045), rng.uniform(0.15, 0.26)
    neck, shoulder = rng.uniform(0.011, 0.018), rng.uniform(0.55, 0.72)
    z0, z1 = -height / 2, height / 2
    zs = z0 + shoulder * height
    profile = [(0.0, z0), (r - 0.002, z0), (r, z0 + 0.003), (r, zs), (0.8 * r, zs + 0.1 * height),
               (neck, zs + 0.2 * height), (neck, z1 - 0.08 * height), (neck + 0.0025, z1 - 0.075 * height),
               (neck + 0.0025, z1), (0.0, z1)]
    mesh = ob._to_trimesh(ob._revolved(profile))
    offset = (mesh.bounds[0, 2] + mesh.bounds[1, 2]) / 2  # _to_trimesh re-centred the mesh
    label = (z0 + 0.04 * height - offset, zs - 0.03 * height - offset)
    body = tx._random_colour(rng)
    cap = tx._random_colour(rng)
    albedo = _cylinder_albedo(texture, r, body, body, label, footprint_m, u_offset,
                              top=(z1 - 0.08 * height - offset, cap))
    return mesh, albedo, True, "low", {"radius_m": round(float(r), 4), "height_m": round(float(height), 4),
                                       "neck_m": round(float(neck), 4)}


def random_spray(rng: np.random.Generator, texture: np.ndarray, footprint_m: float | None,
                 u_offset: float = 0.0) -> tuple:
    r, height = rng.uniform(0.022, 0.035), rng.uniform(0.14, 0.22)
    z0, z1 = -height / 2, height / 2
    zs = z1 - 0.25 * height
    profile = [(0.0, z0), (r, z0), (r, zs), (0.9 * r, zs + 0.05 * height), (0.65 * r, zs + 0.08 * height),
               (0.65 * r, zs + 0.13 * height), (0.55 * r, zs + 0.13 * height), (0.55 * r, z1), (0.0, z1)]
    body = ob._revolved(profile)
    length = rng.uniform(0.02, 0.04)
    nozzle = ob._box((length, 0.012, 0.012), (0.5 * length + 0.1 * r, 0.0, z1 - 0.05 * height))
    hood = ob._box((0.02, 0.028, 0.01), (-0.006, 0.0, z1 + 0.002),
                   rotation_about([0, 1, 0], float(rng.uniform(0.1, 0.5))))
    mesh = ob._to_trimesh(ob._union([body, nozzle, hood]))
    offset = (mesh.bounds[0, 2] + mesh.bounds[1, 2]) / 2
    body_colour = tx._random_colour(rng)
    top = tx._random_colour(rng, saturated=False)
    albedo = _cylinder_albedo(texture, r, body_colour, body_colour, (z0 + 0.1 * height - offset, zs - offset),
                              footprint_m, u_offset, top=(zs - offset, top))
    return mesh, albedo, False, "medium", {"radius_m": round(float(r), 4), "height_m": round(float(height), 4),
                                           "nozzle_m": round(float(length), 4)}


def random_drill(rng: np.random.Generator, texture: np.ndarray, footprint_m: float | None,
                 u_offset: float = 0.0) -> tuple:
    body_r, body_len = rng.uniform(0.024, 0.035), rng.uniform(0.11, 0.16)
    chuck_r, chuck_len = rng.uniform(0.013, 0.02), rng.uniform(0.03, 0.06)
    angle = float(rng.uniform(-0.45, -0.05))
    handle_len = rng.uniform(0.09, 0.13)
    battery = (rng.uniform(0.07, 0.1), rng.uniform(0.06, 0.085), rng.uniform(0.025, 0.04))
    x_back = -0.09
    x_front = x_back + body_len
    handle_x = x_back + 0.45 * body_len
    handle_z = 0.06 - body_r - handle_len / 2 + 0.015  # its top reaches 15 mm into the body
    parts = [
        ob._cylinder_x(body_r, x_back, x_front, 0.06),
        ob._cylinder_x(chuck_r, x_front, x_front + chuck_len, 0.06),
        ob._box((0.035, 0.045, handle_len), (handle_x, 0.0, handle_z), rotation_about([0, 1, 0], angle)),
    ]
    # The battery hangs under the handle's lower end (the handle box turns about its centre).
    end_x = handle_x + handle_len / 2 * math.sin(-angle)
    bottom = handle_z - handle_len / 2 * math.cos(angle) + 0.008
    parts.append(ob._box(battery, (end_x, 0.0, bottom - battery[2] / 2)))
    mesh = ob._to_trimesh(ob._union(parts))
    offset = mesh.bounds.mean(axis=0)  # the re-centring of _to_trimesh
    decals = _planar_albedo(texture, 0.12, footprint_m)
    battery_top = bottom - offset[2] + 0.002
    chuck_from = x_front - offset[0]
    battery_colour = tuple(0.3 * c for c in tx._random_colour(rng, saturated=False))

    def albedo(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        colour = decals(points, normals)
        colour[points[:, 2] < battery_top] = battery_colour
        colour[points[:, 0] > chuck_from] = (0.3, 0.3, 0.32)
        return colour

    shape = {"body_radius_m": round(float(body_r), 4), "body_length_m": round(float(body_len), 4),
             "handle_angle_deg": round(math.degrees(angle), 1), "chuck_length_m": round(float(chuck_len), 4)}
    return mesh, albedo, False, "medium", shape


def random_dino(rng: np.random.Generator, texture: np.ndarray, footprint_m: float | None,
                u_offset: float = 0.0) -> tuple:
    body = rng.uniform(0.85, 1.15, 3)
    neck = rng.uniform(0.8, 1.25)
    tail = rng.uniform(0.75, 1.3)
    head = rng.uniform(0.8, 1.2)
    legs = rng.uniform(0.8, 1.2)
    parts = [
        ob._sphere((0.0, 0.0, 0.0), tuple(float(b) for b in body * [0.062, 0.036, 0.034])),
        ob._sphere((0.088 * neck, 0.0, 0.072 * neck), (0.026 * head, 0.015 * head, 0.016 * head)),
        ob._sphere((0.088 * neck + 0.016 * head, 0.0, 0.072 * neck - 0.008 * head),
                   (0.014 * head, 0.011 * head, 0.009 * head)),
        ob._capsule((0.045, 0.0, 0.012), (0.078 * neck, 0.0, 0.062 * neck), 0.018, 0.012),
        ob._capsule((-0.05, 0.0, 0.004), (-0.105 * tail, 0.004, 0.02), 0.02, 0.009),
        ob._capsule((-0.105 * tail, 0.004, 0.02), (-0.14 * tail, 0.014, 0.045 * tail), 0.009, 0.004),
    ]
    for sx in (-1, 1):
        for sy in (-1, 1):
            foot = (0.036 * sx, 0.026 * sy, -0.06 * legs)
            parts.append(ob._capsule((0.03 * sx, 0.021 * sy, -0.012), foot, 0.013, 0.01))
            parts.append(ob._sphere((0.04 * sx, 0.027 * sy, -0.065 * legs), (0.015, 0.011, 0.006)))
    plates = int(rng.integers(4, 9))
    for i, x in enumerate(np.linspace(-0.06, 0.05, plates)):
        height = 0.012 + 0.006 * math.sin(i)
        parts.append(ob._capsule((float(x), 0.0, 0.026), (float(x) - 0.004, 0.0, 0.032 + height), 0.008, 0.002))
    mesh = ob._to_trimesh(ob._union(parts).scale((0.8, 0.8, 0.8)))
    shape = {"body_scale": [round(float(b), 3) for b in body], "neck": round(float(neck), 3),
             "tail": round(float(tail), 3), "plates": plates}
    return mesh, _planar_albedo(texture, 0.3, footprint_m), False, "high", shape


_RANDOM_BUILDERS = {"box": random_box, "can": random_can, "bottle": random_bottle, "spray": random_spray,
                    "drill": random_drill, "dino": random_dino}


def _object_stream(name: str, seed: int) -> np.random.Generator:
    """The random stream every draw of :func:`make_random_object` for ``name`` and ``seed`` comes from."""
    return np.random.default_rng([seed, 7919, zlib.crc32(name.encode())])


def _class_key(name: str) -> str:
    """The class whose print families ``name`` draws from: ``ycb:NAME`` -> ``NAME``."""
    return name[4:] if name.startswith("ycb:") else name


def random_print_family(name: str, seed: int) -> str:
    """The print family (``gtr.synth.prints.PRINT_FAMILIES``) that :func:`make_random_object` draws for
    ``name`` and ``seed``, without drawing the print or building the mesh (its first draw): for picking
    seeds of one family, e.g. banded ("stripes") cans for development."""
    return _family(_class_key(name), _object_stream(name, seed))


def make_random_object(name: str, seed: int, ycb_dir: str | Path | None = None, footprint_m: float | None = None,
                       facing_u: float = 0.5) -> ob.SynthObject:
    """A randomised object of class ``name`` (or ``ycb:NAME`` with a random print), drawn from ``seed``;
    its print is prefiltered to ``footprint_m`` (metres per pixel at the object, :func:`prefilter`).
    Cylindrical prints are turned so that their u = 0.5 (where a stripes or plain print has its one
    symmetry-breaking mark) lies within ±36° of ``facing_u`` (the cylinder angle that faces the camera at
    the first frame, in turns): without it in view at the start, a symmetric object's spin before the mark
    appears is unobservable, and the offset it leaves cannot be recovered by any tracker.

    The draw is independent of the classic objects' (``make_object``) random stream."""
    rng = _object_stream(name, seed)
    key = _class_key(name)
    family = _family(key, rng)
    _, texture = draw_print(TEXTURE_SIZE, rng, family)
    specular, shininess = _material(rng)
    u_offset = 0.5 - facing_u + float(rng.uniform(-0.1, 0.1))
    if name.startswith("ycb:"):
        if ycb_dir is None:
            raise ValueError("a YCB object needs ycb_dir (the folder of ../shared/data/ycb)")
        mesh = ob.load_ycb_mesh(key, ycb_dir)
        symmetric = key in ("TomatoSoupCan",)
        albedo, geometry, shape = _planar_albedo(texture, 0.2, footprint_m), "real", None
    elif name in _RANDOM_BUILDERS:
        mesh, albedo, symmetric, geometry, shape = _RANDOM_BUILDERS[name](rng, texture, footprint_m, u_offset)
    else:
        known = ", ".join(ob.PROCEDURAL_OBJECTS + tuple(f"ycb:{n}" for n in ob.YCB_OBJECTS))
        raise ValueError(f"unknown object {name!r}; choose one of {known}")
    appearance = {"busy": "high", "text": "high", "stripes": "medium", "sparse_marks": "low", "plain": "low"}[family]
    return ob.SynthObject(key, mesh, albedo, symmetric, appearance, geometry, specular=specular,
                          shininess=shininess, print_family=family, shape=shape)
