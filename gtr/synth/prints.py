"""Print families for randomised synthetic objects (``SynthSpec.variety = random``).

Real packaging falls into a few families, and the tracker must hold on all of them, not on one
sample: large flat-colour areas with sparse thin marks (a wave line, thin stripes, a small logo, a bar,
a diamond — the print that lets a can spin unseen), stripes and rims, text, busy full prints, and
nearly plain. Each family draws a float32 texture [S, S, 3] in [0, 1]; objects map it with their own
UV (cylindrical for revolved objects, planar otherwise), u and v in texture periods.
"""

from __future__ import annotations

import cv2
import numpy as np

from gtr.synth import textures as tx

PRINT_FAMILIES = ("sparse_marks", "stripes", "text", "busy", "plain")


def _colour8(rgb) -> tuple[int, int, int]:
    return tuple(int(np.clip(c, 0.0, 1.0) * 255) for c in rgb)


def _flat_base(size: int, rng: np.random.Generator) -> np.ndarray:
    """One flat colour with a faint large-scale tint (printing is never perfectly uniform)."""
    base = np.asarray(tx._random_colour(rng, saturated=bool(rng.random() < 0.6)), np.float32)
    tint = 0.97 + 0.06 * tx.smooth_noise(size, rng, size / 3)
    return np.ascontiguousarray((np.clip(base * tint, 0, 1) * 255).astype(np.uint8))


def _contrast(rgb: np.ndarray, rng: np.random.Generator, dark: bool) -> tuple[int, int, int]:
    """A mark colour that stands off the base: dark or light, a little hue."""
    hue = np.asarray(tx._random_colour(rng), np.float32)
    return _colour8(hue * 0.25 if dark else 0.75 + 0.25 * hue)


def _logo(tex: np.ndarray, rng: np.random.Generator, scale: float, centre_u: float | None = None) -> None:
    """A small logo patch: a filled ellipse with a short word on it, at ``centre_u`` (texture periods) or
    anywhere."""
    size = tex.shape[0]
    cx = int(centre_u * size) if centre_u is not None else int(rng.integers(size // 8, size * 7 // 8))
    cy = int(rng.integers(size // 4, size * 3 // 4))
    rx, ry = int(size * scale), int(size * scale * rng.uniform(0.4, 0.8))
    cv2.ellipse(tex, (cx, cy), (rx, ry), 0.0, 0, 360, _colour8(tx._random_colour(rng)), -1, cv2.LINE_AA)
    word = tx._WORDS[int(rng.integers(len(tx._WORDS)))]
    font = 0.35 * rx / 40.0
    (w, h), _ = cv2.getTextSize(word, cv2.FONT_HERSHEY_SIMPLEX, font, 1)
    cv2.putText(tex, word, (cx - w // 2, cy + h // 2), cv2.FONT_HERSHEY_SIMPLEX, font,
                _contrast(tex[cy, cx] / 255.0, rng, dark=True), max(1, int(2 * font)), cv2.LINE_AA)


def sparse_marks(size: int, rng: np.random.Generator) -> np.ndarray:
    """Mostly one flat colour: a thin dark wave running round (its height varies with u), two thin light
    stripes, one small logo, a small bar and a diamond."""
    tex = _flat_base(size, rng)
    base = tex[size // 2, size // 2] / 255.0
    cycles = int(rng.integers(1, 4))
    centre, amplitude = rng.uniform(0.35, 0.65), rng.uniform(0.05, 0.15)
    u = np.arange(size + 1)
    wave_v = (centre + amplitude * np.sin(2 * np.pi * cycles * u / size + rng.uniform(0, 2 * np.pi))) * size
    points = np.stack([u, wave_v], axis=1).astype(np.int32)
    cv2.polylines(tex, [points], False, _contrast(base, rng, dark=True), int(rng.integers(3, 7)), cv2.LINE_AA)
    for v in rng.uniform(0.12, 0.88, 2):
        cv2.line(tex, (0, int(v * size)), (size - 1, int(v * size)), _contrast(base, rng, dark=False),
                 int(rng.integers(3, 8)))
    _logo(tex, rng, scale=rng.uniform(0.04, 0.07))
    bx, by = int(rng.integers(0, size - size // 10)), int(rng.integers(size // 6, size * 5 // 6))
    cv2.rectangle(tex, (bx, by), (bx + size // int(rng.integers(12, 24)), by + size // 60),
                  _contrast(base, rng, dark=True), -1)
    dx, dy, r = int(rng.integers(size // 10, size * 9 // 10)), int(rng.integers(size // 6, size * 5 // 6)), size // 40
    diamond = np.array([[dx, dy - r], [dx + r, dy], [dx, dy + r], [dx - r, dy]], np.int32)
    cv2.fillPoly(tex, [diamond], _contrast(base, rng, dark=bool(rng.random() < 0.5)), cv2.LINE_AA)
    return tex.astype(np.float32) / 255.0


def stripes(size: int, rng: np.random.Generator) -> np.ndarray:
    """Horizontal bands and rims (rotation-invariant on a cylinder) with one logo patch at u = 0.5 (the only
    mark that breaks a cylinder's symmetry; objects put u = 0.5 in view at the first frame)."""
    tex = np.ascontiguousarray((tx.stripes_texture(size, rng, int(rng.integers(4, 10))) * 255).astype(np.uint8))
    _logo(tex, rng, scale=rng.uniform(0.06, 0.12), centre_u=0.5)
    return tex.astype(np.float32) / 255.0


def text(size: int, rng: np.random.Generator) -> np.ndarray:
    """A flat label covered in lines of words (ingredients, brand lines)."""
    tex = _flat_base(size, rng)
    base = tex[0, 0] / 255.0
    ink = _contrast(base, rng, dark=bool(np.mean(base) > 0.45))
    rows = int(rng.integers(6, 16))
    for row in range(rows):
        y = int((row + 0.8) * size / rows)
        x = int(rng.integers(0, size // 6))
        scale = float(rng.uniform(0.6, 1.4)) * size / 1024
        while x < size:
            word = tx._WORDS[int(rng.integers(len(tx._WORDS)))]
            cv2.putText(tex, word, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, ink, max(1, int(2.5 * scale)),
                        cv2.LINE_AA)
            x += int(cv2.getTextSize(word, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0] + rng.uniform(10, 40) * scale)
    return tex.astype(np.float32) / 255.0


def busy(size: int, rng: np.random.Generator) -> np.ndarray:
    """A full print: many coloured shapes and words."""
    return tx.print_texture(size, rng, n_shapes=int(rng.integers(80, 200)), n_words=int(rng.integers(15, 45)))


def plain(size: int, rng: np.random.Generator) -> np.ndarray:
    """Nearly plain: one colour, a faint mottle and one small mark."""
    base = np.asarray(tx._random_colour(rng, saturated=bool(rng.random() < 0.5)), np.float32)
    mottle = 0.93 + 0.07 * tx.smooth_noise(size, rng, size / 8)
    tex = np.ascontiguousarray((np.clip(base * mottle, 0, 1) * 255).astype(np.uint8))
    _logo(tex, rng, scale=rng.uniform(0.025, 0.045), centre_u=0.5)
    return tex.astype(np.float32) / 255.0


_FAMILIES = {"sparse_marks": sparse_marks, "stripes": stripes, "text": text, "busy": busy, "plain": plain}


def draw_print(size: int, rng: np.random.Generator, family: str | None = None) -> tuple[str, np.ndarray]:
    """(family, texture) — the family drawn uniformly unless given."""
    family = family or PRINT_FAMILIES[int(rng.integers(len(PRINT_FAMILIES)))]
    if family not in _FAMILIES:
        raise ValueError(f"unknown print family {family!r}; choose one of {PRINT_FAMILIES}")
    return family, _FAMILIES[family](size, rng)
