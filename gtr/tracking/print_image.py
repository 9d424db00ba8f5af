"""Print images: the appearance of a spinning axis-symmetric object without its static shading.

An axis-symmetric object turning about its own axis shows the same surface geometry at every pixel, so
its shading, shadow terminator and highlights stay fixed to the camera while the print moves through
them. Compared in plain (even locally normalised) images, those static edges vote for "no spin" and the
photometric spin scan lags the true turn. The per-pixel median over keyframes spread over some turn is
that static appearance; dividing each image by it leaves the print.
"""

from __future__ import annotations

import cv2
import numpy as np

from gtr.tracking.direct import photometric_image

Box = tuple[int, int, int, int]  # (x0, y0, x1, y1) pixels, x1 / y1 exclusive


def static_background(grays: list[np.ndarray], shifts_px: list[np.ndarray], box: Box) -> np.ndarray:
    """Per-pixel median of grey images [H, W] (uint8 or float), image ``i`` shifted by ``shifts_px[i]``
    = (du, dv) pixels, over ``box``: float32 [y1 − y0, x1 − x0]. The shifts follow a point of the spin
    axis, so the object's silhouette stays in place when its centre drifts."""
    x0, y0, x1, y1 = box
    stack = []
    for gray, (du, dv) in zip(grays, shifts_px):
        warp = np.float32([[1, 0, du - x0], [0, 1, dv - y0]])
        stack.append(cv2.warpAffine(gray.astype(np.float32), warp, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_REPLICATE))
    return np.median(np.stack(stack), axis=0).astype(np.float32)


def print_image(gray: np.ndarray, background: np.ndarray, box: Box, sigma_px: float = 2.0) -> np.ndarray:
    """The locally normalised image (:func:`photometric_image`, window σ ``sigma_px``) of ``gray`` after
    dividing it by its ``background`` (:func:`static_background`) inside ``box``; float32 [H, W]."""
    x0, y0, x1, y1 = box
    image = gray.astype(np.float32).copy()
    image[y0:y1, x0:x1] = 128.0 * (image[y0:y1, x0:x1] + 4.0) / (background + 4.0)
    return photometric_image(image, sigma_px)


def mask_box(mask: np.ndarray, margin_px: int = 8) -> Box | None:
    """The mask's bounding box grown by ``margin_px`` and clipped to the image; None for an empty mask."""
    v, u = np.nonzero(mask)
    if len(u) == 0:
        return None
    h, w = mask.shape
    return (max(int(u.min()) - margin_px, 0), max(int(v.min()) - margin_px, 0),
            min(int(u.max()) + margin_px + 1, w), min(int(v.max()) + margin_px + 1, h))
