"""A first-frame object mask from a prompt: a box around the object, or a point on it.

``first_mask=box:x0,y0,x1,y1`` (pixels, x right, y down; x1, y1 exclusive) or ``first_mask=point:u,v``; on
Hydra's command line ``first_mask=[x0,y0,x1,y1]`` or ``first_mask=[u,v]``.
The mask comes from depth first and colour second:

1. the dominant planes in a ring of pixels around the box (the table, a wall) are found in 3D (seeded RANSAC)
   and every box pixel on one of them is background (a point prompt: the frame's dominant planes are
   removed first, and the box is the point's depth piece, grown by ``point_box_margin``);
2. the rest of the box is cut at depth discontinuities; the piece that covers most of the box's centre
   (for a point: the piece under the point), with the pieces touching it that lie no farther back (a
   part that stands out in depth: a chuck, a handle), is the object's depth mask;
3. GrabCut on the colour image, seeded with that piece as object (sure inside, probable at its outline;
   box pixels without depth probable object too), the planes, what lies far behind it and everything
   outside the box as background, settles the outline (pixels without depth, a dark rim the depth missed);
4. the largest connected piece of the result that overlaps the depth mask, its holes filled where they
   have no depth (a hole through the object shows what lies behind it), is the mask.

Units: metres for depth and distances, pixels for the image; camera frame = OpenCV.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np

from gtr.geometry import backproject, dominant_planes, subsample


@dataclass(frozen=True)
class MaskPrompt:
    """A parsed prompt: ``kind`` box (``values`` = x0, y0, x1, y1) or point (``values`` = u, v), pixels."""

    kind: str
    values: tuple[int, ...]

    def __str__(self) -> str:
        return f"{self.kind}:{','.join(str(v) for v in self.values)}"


@dataclass(frozen=True)
class PromptMaskConfig:
    """Settings of :func:`mask_from_prompt` (metres, pixels)."""

    ring_px: int = 30                 # the ring around the box the background planes are fitted on
    plane_tol_m: float = 0.006        # box pixels this close to a background plane are background
    plane_min_share: float = 0.15     # a plane holds at least this share of the ring's points
    edge_m: float = 0.015             # a depth step above this between neighbours cuts the pieces apart
    behind_m: float = 0.05            # box pixels this far behind the object's piece are background
    join_behind_m: float = 0.01       # touching pieces no farther behind the object's piece join it
    grabcut_iterations: int = 4
    point_box_margin: float = 0.3     # a point prompt: the box is its depth piece grown by this share
    min_pixels: int = 200             # fewer object pixels: nothing object-like was found


class PromptError(ValueError):
    """The prompt cannot be parsed or finds no object; the message says why."""


def parse_prompt(text: str | list | tuple, width: int | None = None, height: int | None = None) -> MaskPrompt:
    """``box:x0,y0,x1,y1`` or ``point:u,v`` → :class:`MaskPrompt`; checked against the image size when given.
    A list of 4 numbers is a box, of 2 a point (Hydra's ``first_mask=[x0,y0,x1,y1]``: a comma outside a list
    or quotes would start a sweep there)."""
    if isinstance(text, (list, tuple)) or type(text).__name__ == "ListConfig":
        values = list(text)
        kind = {4: "box", 2: "point"}.get(len(values))
        if kind is None:
            raise PromptError(f"first_mask={values}: a list must hold 4 numbers (a box) or 2 (a point)")
        text = f"{kind}:{','.join(str(v) for v in values)}"
    match = re.fullmatch(r"\s*(box|point)\s*:\s*([-\d\s,]+)", str(text))
    if match is None:
        raise PromptError(f"first_mask={text!r}: expected box:x0,y0,x1,y1 or point:u,v (pixels)")
    kind = match.group(1)
    try:
        values = tuple(int(v) for v in match.group(2).split(","))
    except ValueError:
        raise PromptError(f"first_mask={text!r}: the coordinates must be whole pixels") from None
    if len(values) != (4 if kind == "box" else 2):
        raise PromptError(f"first_mask={text!r}: {kind} takes {4 if kind == 'box' else 2} numbers")
    if kind == "box" and (values[2] - values[0] < 8 or values[3] - values[1] < 8):
        raise PromptError(f"first_mask={text!r}: the box needs x1 > x0 and y1 > y0, at least 8 pixels each way")
    if width is not None and height is not None:
        xs, ys = values[0::2], values[1::2]
        limit_x, limit_y = (width, height) if kind == "box" else (width - 1, height - 1)
        if min(xs + ys) < 0 or max(xs) > limit_x or max(ys) > limit_y:
            raise PromptError(f"first_mask={text!r}: lies outside the {width}x{height} image")
    return MaskPrompt(kind, values)


def mask_from_prompt(rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, prompt: MaskPrompt,
                     config: PromptMaskConfig = PromptMaskConfig()) -> np.ndarray:
    """[H, W] bool object mask of the frame (``rgb`` [H, W, 3] uint8, ``depth_m`` [H, W] metres, 0 = no
    depth, ``K`` 3x3) from ``prompt``; raises :class:`PromptError` when nothing object-like is found."""
    height, width = depth_m.shape
    valid = np.isfinite(depth_m) & (depth_m > 0)
    depth = np.where(valid, depth_m, 0.0).astype(np.float32)
    if prompt.kind == "point":  # the box: the point's depth piece once the frame's big planes are gone
        u, v = prompt.values
        point = _point_near(depth, K, u, v)
        if point is None:
            raise PromptError(f"first_mask={prompt}: no depth at or near the point")
        planes = _on_planes(depth, valid, K, valid, valid, config, keep=point)
        pieces = _depth_pieces(depth, valid & ~planes, config.edge_m)
        label = _piece_near(pieces, u, v)
        if label == 0:
            raise PromptError(f"first_mask={prompt}: no depth at or near the point")
        ys, xs = np.nonzero(pieces == label)
        grow_x = int(config.point_box_margin * (xs.max() - xs.min() + 1)) + 2
        grow_y = int(config.point_box_margin * (ys.max() - ys.min() + 1)) + 2
        box = (max(xs.min() - grow_x, 0), max(ys.min() - grow_y, 0),
               min(xs.max() + 1 + grow_x, width), min(ys.max() + 1 + grow_y, height))
    else:
        box = prompt.values
    x0, y0, x1, y1 = box
    inside = np.zeros((height, width), bool)
    inside[y0:y1, x0:x1] = True

    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * config.ring_px + 1, 2 * config.ring_px + 1))
    ring = (cv2.dilate(inside.astype(np.uint8), kernel) > 0) & ~inside & valid
    background = ~inside | _on_planes(depth, valid, K, ring, inside, config)
    candidates = inside & valid & ~background
    pieces = _depth_pieces(depth, candidates, config.edge_m)
    if prompt.kind == "point":
        label = _piece_near(pieces, *prompt.values)
    else:
        label = _central_piece(pieces, box)
    if label == 0:
        raise PromptError(f"first_mask={prompt}: no object-like region in the box (every pixel with depth "
                          f"lies on the table or wall around it)")
    seed = _join_touching_pieces(pieces, label, depth, config)
    if seed.sum() < config.min_pixels:
        raise PromptError(f"first_mask={prompt}: the object-like region in the box has only {int(seed.sum())} "
                          f"pixels with depth (at least {config.min_pixels} needed)")
    far = valid & (depth > np.percentile(depth[seed], 98) + config.behind_m)
    behind = (background | far) & valid  # colour never takes back what the depth put on the table or behind
    # Box pixels without depth start as probable object: a dark or glossy part (a battery, a rim) often
    # has none, and the colour models decide them.
    mask = _grabcut(rgb, seed | (inside & ~valid), inside, background | far, config.grabcut_iterations) & ~behind
    mask = _largest_overlapping(mask, seed)
    return _fill_holes(mask) & ~behind  # a hole through the object shows what lies behind it


def overlay(rgb: np.ndarray, mask: np.ndarray, prompt: MaskPrompt | None = None) -> np.ndarray:
    """[H, W, 3] uint8 RGB image: the mask tinted over ``rgb``, its outline, and the prompt drawn."""
    out = rgb.astype(np.float32)
    out[mask] = 0.55 * out[mask] + 0.45 * np.array([40.0, 220.0, 80.0])
    out = out.astype(np.uint8)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, (255, 255, 0), 1)
    if prompt is not None and prompt.kind == "box":
        x0, y0, x1, y1 = prompt.values
        cv2.rectangle(out, (x0, y0), (x1 - 1, y1 - 1), (255, 60, 60), 1)
    elif prompt is not None:
        cv2.drawMarker(out, tuple(prompt.values), (255, 60, 60), cv2.MARKER_CROSS, 12, 2)
    return out


def _depth_pieces(depth: np.ndarray, region: np.ndarray, edge_m: float) -> np.ndarray:
    """[H, W] int32 labels (0 = none) of the region's pieces, cut where neighbouring depths differ by more
    than ``edge_m``."""
    step = np.zeros(depth.shape, bool)
    dx = np.abs(np.diff(depth, axis=1)) > edge_m
    dy = np.abs(np.diff(depth, axis=0)) > edge_m
    step[:, 1:] |= dx
    step[:, :-1] |= dx
    step[1:, :] |= dy
    step[:-1, :] |= dy
    _, labels = cv2.connectedComponents((region & ~step).astype(np.uint8), connectivity=4)
    return labels


def _point_near(depth: np.ndarray, K: np.ndarray, u: int, v: int, radius: int = 6) -> np.ndarray | None:
    """The camera-frame 3D point (metres) of pixel (u, v), else of the median depth within ``radius``."""
    window = depth[max(v - radius, 0):v + radius + 1, max(u - radius, 0):u + radius + 1]
    z = float(depth[v, u]) if depth[v, u] > 0 else (float(np.median(window[window > 0])) if (window > 0).any()
                                                    else 0.0)
    if z <= 0:
        return None
    return np.array([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])


def _join_touching_pieces(labels: np.ndarray, label: int, depth: np.ndarray, config: PromptMaskConfig,
                          rounds: int = 3) -> np.ndarray:
    """[H, W] bool: piece ``label`` with the pieces that touch it (within 2 px) and lie no farther back than
    ``join_behind_m`` behind it — a part that stands out in depth (a drill's chuck, a handle) is cut off by
    the depth step but belongs to the object; what lies behind it does not."""
    seed = labels == label
    limit = float(np.percentile(depth[seed], 98)) + config.join_behind_m
    kernel = np.ones((5, 5), np.uint8)
    for _ in range(rounds):
        ring = (cv2.dilate(seed.astype(np.uint8), kernel) > 0) & ~seed
        touching = [t for t in np.unique(labels[ring]) if t > 0]
        joined = [t for t in touching if np.median(depth[labels == t]) <= limit]
        if not joined:
            break
        seed |= np.isin(labels, joined)
    return seed


def _piece_near(labels: np.ndarray, u: int, v: int, radius: int = 6) -> int:
    """The label under (u, v), else the most common one within ``radius`` pixels (0 = none)."""
    if labels[v, u]:
        return int(labels[v, u])
    window = labels[max(v - radius, 0):v + radius + 1, max(u - radius, 0):u + radius + 1]
    found = window[window > 0]
    return int(np.bincount(found).argmax()) if len(found) else 0


def _central_piece(labels: np.ndarray, box: tuple[int, ...]) -> int:
    """The label with most pixels in the central half of the box (each side shrunk by a quarter)."""
    x0, y0, x1, y1 = box
    qx, qy = (x1 - x0) // 4, (y1 - y0) // 4
    centre = labels[y0 + qy:y1 - qy, x0 + qx:x1 - qx]
    found = centre[centre > 0]
    return int(np.bincount(found).argmax()) if len(found) else 0


def _on_planes(depth: np.ndarray, valid: np.ndarray, K: np.ndarray, fit_region: np.ndarray, region: np.ndarray,
               config: PromptMaskConfig, keep: np.ndarray | None = None) -> np.ndarray:
    """[H, W] bool: ``region`` pixels within ``plane_tol_m`` of one of the (up to three) dominant planes of
    the ``fit_region`` pixels' points (each holding ``plane_min_share`` of them), but for a plane through
    the 3D point ``keep`` (the prompt's point lies on the object, not on the background)."""
    ring = fit_region & valid
    points = subsample(backproject(depth, K, ring), 4000)
    on_plane = np.zeros(depth.shape, bool)
    if len(points) < 200:
        return on_plane
    box_pixels = region & valid
    box_points = backproject(depth, K, box_pixels)
    hit = np.zeros(len(box_points), bool)
    for plane in dominant_planes(points, config.plane_tol_m, config.plane_min_share, np.random.default_rng(0)):
        if keep is None or abs(keep @ plane[:3] + plane[3]) >= 2 * config.plane_tol_m:
            hit |= np.abs(box_points @ plane[:3] + plane[3]) < config.plane_tol_m
    on_plane[box_pixels] = hit  # backproject walks the pixels in the same (row-major) order
    return on_plane


def _grabcut(rgb: np.ndarray, seed: np.ndarray, inside: np.ndarray, background: np.ndarray,
             iterations: int) -> np.ndarray:
    """GrabCut from a mask: ``seed`` probable object (more than 3 px inside it: sure object), the rest of
    the box probable background, ``background`` (and everything outside the box) sure background."""
    labels = np.full(seed.shape, cv2.GC_BGD, np.uint8)
    labels[inside] = cv2.GC_PR_BGD
    labels[seed] = cv2.GC_PR_FGD
    # The seed's inside is object for sure: a dark face on a dark mat is the object by its depth, whatever
    # its colour says; only its outline is left to the colour models.
    core = cv2.erode(seed.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    labels[core] = cv2.GC_FGD
    labels[background & ~seed] = cv2.GC_BGD
    if not (labels == cv2.GC_BGD).any() or iterations <= 0:
        return seed.copy()
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    background_model = np.zeros((1, 65), np.float64)
    object_model = np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)
    cv2.grabCut(bgr, labels, None, background_model, object_model, iterations, cv2.GC_INIT_WITH_MASK)
    return (labels == cv2.GC_FGD) | (labels == cv2.GC_PR_FGD)


def _largest_overlapping(mask: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """The connected piece of ``mask`` that shares most pixels with ``seed``."""
    count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if count <= 1:
        return seed.copy()
    shared = np.bincount(labels[seed & mask], minlength=count)
    shared[0] = 0
    return labels == int(shared.argmax()) if shared.max() > 0 else seed.copy()


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """``mask`` with every hole (background not reachable from the image border) filled."""
    padded = np.pad(mask.astype(np.uint8), 1)
    flood = padded.copy()
    cv2.floodFill(flood, None, (0, 0), 1)
    return mask | (flood[1:-1, 1:-1] == 0)
