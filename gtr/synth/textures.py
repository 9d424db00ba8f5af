"""Procedural texture images and samplers for the synthetic generator (all seeded, all numpy/OpenCV).

Textures are float32 [S, S, 3] images in [0, 1]; samplers take texture coordinates in texture
periods (1.0 = one full image) and wrap around.
"""

from __future__ import annotations

import cv2
import numpy as np

_WORDS = ("GTR", "ACME", "OIL", "SOUP", "500ml", "BIO", "NEW!", "ZX-9", "Extra", "fresh", "42", "SPRAY")


def smooth_noise(size: int, rng: np.random.Generator, scale_px: float, channels: int = 1) -> np.ndarray:
    """Band-limited noise [size, size, channels] in [0, 1] with features of about ``scale_px`` pixels."""
    coarse = max(2, int(round(size / scale_px)))
    small = rng.random((coarse, coarse, channels)).astype(np.float32)
    # Wrap-around so the texture tiles seamlessly.
    small = np.concatenate([small, small[:1]], axis=0)
    small = np.concatenate([small, small[:, :1]], axis=1)
    big = cv2.resize(small, (size + size // coarse, size + size // coarse), interpolation=cv2.INTER_CUBIC)
    big = big[:size, :size]
    if big.ndim == 2:
        big = big[:, :, None]
    lo, hi = big.min(), big.max()
    return (big - lo) / max(hi - lo, 1e-6)


def _random_colour(rng: np.random.Generator, saturated: bool = True) -> tuple[float, float, float]:
    hue = rng.random() * 180.0
    sat = 200.0 if saturated else 80.0
    val = 150.0 + 100.0 * rng.random()
    hsv = np.array([[[hue, sat + 55.0 * rng.random() * saturated, val]]], dtype=np.float32)
    rgb = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)[0, 0] / 255.0
    return tuple(float(c) for c in rgb)


def print_texture(size: int, rng: np.random.Generator, n_shapes: int, n_words: int,
                  base: tuple[float, float, float] | None = None) -> np.ndarray:
    """A packaging-like print: a tinted base, coloured rectangles, discs, lines and words.

    ``n_shapes`` and ``n_words`` set the appearance complexity (keypoint density).
    """
    base = base if base is not None else _random_colour(rng, saturated=False)
    tint = np.clip(np.asarray(base, np.float32) * (0.85 + 0.3 * smooth_noise(size, rng, size / 6)), 0, 1)
    tex = np.ascontiguousarray((tint * 255).astype(np.uint8))  # OpenCV draws text on 8-bit images only

    def colour8(rgb: tuple[float, float, float]) -> tuple[int, int, int]:
        return tuple(int(c * 255) for c in rgb)

    for _ in range(n_shapes):
        colour = colour8(_random_colour(rng))
        kind = rng.integers(3)
        cx, cy = (int(v) for v in rng.integers(0, size, 2))
        r = int(rng.integers(size // 40, size // 8))
        if kind == 0:
            cv2.rectangle(tex, (cx - r, cy - r // 2), (cx + r, cy + r // 2), colour, -1)
        elif kind == 1:
            cv2.circle(tex, (cx, cy), r // 2, colour, -1)
        else:
            ex, ey = (int(v) for v in rng.integers(0, size, 2))
            cv2.line(tex, (cx, cy), (ex, ey), colour, int(rng.integers(2, 6)))
    for _ in range(n_words):
        word = _WORDS[int(rng.integers(len(_WORDS)))]
        org = (int(rng.integers(0, size * 3 // 4)), int(rng.integers(size // 10, size)))
        scale = float(rng.uniform(0.8, 2.2)) * size / 512
        dark = colour8(tuple(c * 0.25 for c in _random_colour(rng)))
        cv2.putText(tex, word, org, cv2.FONT_HERSHEY_SIMPLEX, scale, dark, max(1, int(3 * scale)), cv2.LINE_AA)
    return tex.astype(np.float32) / 255.0


def stripes_texture(size: int, rng: np.random.Generator, n_bands: int) -> np.ndarray:
    """Horizontal bands (colour depends on v only): rotation-invariant texture on a cylinder."""
    tex = np.empty((size, size, 3), np.float32)
    edges = np.sort(rng.integers(0, size, n_bands))
    colour = _random_colour(rng)
    start = 0
    for edge in list(edges) + [size]:
        tex[start:edge] = colour
        colour = _random_colour(rng)
        start = edge
    return tex


def sample(texture: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear, wrapped lookup: u, v [N] in texture periods -> colours [N, 3]."""
    size_v, size_u = texture.shape[:2]
    x = (np.asarray(u) % 1.0) * size_u - 0.5
    y = (np.asarray(v) % 1.0) * size_v - 0.5
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx = (x - x0)[:, None].astype(np.float32)
    fy = (y - y0)[:, None].astype(np.float32)
    x0 %= size_u
    y0 %= size_v
    x1 = (x0 + 1) % size_u
    y1 = (y0 + 1) % size_v
    top = texture[y0, x0] * (1 - fx) + texture[y0, x1] * fx
    bottom = texture[y1, x0] * (1 - fx) + texture[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def planar_uv(points: np.ndarray, normals: np.ndarray, metres_per_period: float) -> tuple[np.ndarray, np.ndarray]:
    """Dominant-axis planar mapping: each point takes the two coordinates orthogonal to its normal's
    largest component; each of the six (axis, sign) faces reads a different part of the texture."""
    axis = np.argmax(np.abs(normals), axis=1)
    sign = np.take_along_axis(normals, axis[:, None], axis=1)[:, 0] >= 0
    first = np.where(axis == 0, points[:, 1], points[:, 0])
    second = np.where(axis == 2, points[:, 1], points[:, 2])
    face = axis * 2 + sign
    u = first / metres_per_period + 0.31 * face
    v = second / metres_per_period + 0.17 * face
    return u, v


def cylindrical_uv(points: np.ndarray, metres_per_period_v: float) -> tuple[np.ndarray, np.ndarray]:
    """Cylinder mapping about the object z axis: u = angle / 2π (one period around), v = z / period."""
    angle = np.arctan2(points[:, 1], points[:, 0])
    u = angle / (2 * np.pi) + 0.5
    v = points[:, 2] / metres_per_period_v
    return u, v
