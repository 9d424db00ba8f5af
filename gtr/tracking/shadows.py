"""Pixels whose lighting changed between a keyframe and a frame: a shadow cast by something moving (a hand
sweeping between the light and the object) darkens the surface without changing its colour. A dense matcher
follows the shadow's edge across a low-texture surface, and the registration then slides the object with it.
"""

from __future__ import annotations

import cv2
import numpy as np

from gtr.geometry import backproject, invert_pose, project, transform_points


def lighting_changes(rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, kf_rgb: np.ndarray,
                     kf_mask: np.ndarray, K: np.ndarray, motion: np.ndarray, ratio: float = 0.75,
                     chroma_tol: float = 0.03, dilate_px: int = 8, min_level: float = 12.0) -> np.ndarray:
    """[H, W] bool: object pixels of the frame whose brightness differs from the keyframe's at the same
    surface point by more than ``ratio`` (darker than ``ratio`` x, or brighter than 1 / ``ratio`` x) while
    their chromaticity (r, g, b over their sum) stays within ``chroma_tol`` — a change of light, not of print
    — grown by ``dilate_px``. ``motion``: keyframe -> frame (camera frame, 4x4), e.g. the predicted one;
    ``rgb`` / ``kf_rgb`` uint8 [H, W, 3]; pixels darker than ``min_level`` (of 255) are never judged."""
    h, w = mask.shape
    ys, xs = np.nonzero(mask & (depth_m > 0))
    changed = np.zeros((h, w), bool)
    if len(ys) == 0:
        return changed
    points = backproject(depth_m, K, mask & (depth_m > 0))
    uv = np.round(project(transform_points(invert_pose(motion), points), K)).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    ys, xs, uv = ys[inside], xs[inside], uv[inside]
    seen = kf_mask[uv[:, 1], uv[:, 0]]
    ys, xs, uv = ys[seen], xs[seen], uv[seen]
    now = rgb[ys, xs].astype(np.float32)
    then = kf_rgb[uv[:, 1], uv[:, 0]].astype(np.float32)
    level_now, level_then = now.sum(axis=1), then.sum(axis=1)
    judged = (level_now > 3 * min_level) & (level_then > 3 * min_level)
    scale = level_now / np.maximum(level_then, 1e-6)
    relit = (scale < ratio) | (scale > 1.0 / ratio)
    chroma = np.abs(now / np.maximum(level_now, 1e-6)[:, None] - then / np.maximum(level_then, 1e-6)[:, None]).max(axis=1)
    hit = judged & relit & (chroma < chroma_tol)
    changed[ys[hit], xs[hit]] = True
    if dilate_px > 0 and changed.any():
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1, 2 * dilate_px + 1))
        changed = cv2.dilate(changed.astype(np.uint8), kernel) > 0
    return changed
