"""Sensor-noise models for synthetic RGB-D frames.

``realistic`` follows the structured-light/ToF noise seen on Kinect/RealSense data: axial noise that
grows with depth (Nguyen et al. 2012: sigma_z = 1.2 mm + 1.9 mm * (z - 0.4 m)^2), millimetre
quantisation, dropout at depth discontinuities plus sparse speckle holes, a mask that is off by a
pixel or two at its boundary, and mild RGB blur and noise.
"""

from __future__ import annotations

import cv2
import numpy as np


def axial_sigma_m(depth_m: np.ndarray) -> np.ndarray:
    """Standard deviation (metres) of axial depth noise at depth ``depth_m``."""
    return 0.0012 + 0.0019 * (depth_m - 0.4) ** 2


def to_depth_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> uint16 millimetres (rounded; 0 stays invalid)."""
    return np.clip(np.round(depth_m * 1000.0), 0, 65535).astype(np.uint16)


def noisy_depth(depth_m: np.ndarray, rng: np.random.Generator, edge_jump_m: float = 0.02,
                edge_dropout: float = 0.6, speckle: float = 0.004) -> np.ndarray:
    """Axial noise, dropout at depth edges and speckle holes; returns metres (0 = invalid)."""
    valid = depth_m > 0
    noisy = depth_m + rng.normal(size=depth_m.shape).astype(np.float32) * axial_sigma_m(depth_m)
    local_max = cv2.dilate(depth_m, np.ones((3, 3), np.uint8))
    local_min = cv2.erode(np.where(valid, depth_m, 1e3).astype(np.float32), np.ones((3, 3), np.uint8))
    edges = (local_max - local_min) > edge_jump_m
    drop = (edges & (rng.random(depth_m.shape) < edge_dropout)) | (rng.random(depth_m.shape) < speckle)
    noisy[drop | ~valid] = 0.0
    return noisy.astype(np.float32)


def jitter_mask(mask: np.ndarray, rng: np.random.Generator, max_px: int = 2) -> np.ndarray:
    """Grow or shrink the mask by up to ``max_px`` pixels and flip random boundary pixels."""
    m = mask.astype(np.uint8)
    amount = int(rng.integers(-max_px, max_px + 1))
    kernel = np.ones((3, 3), np.uint8)
    if amount > 0:
        m = cv2.dilate(m, kernel, iterations=amount)
    elif amount < 0:
        m = cv2.erode(m, kernel, iterations=-amount)
    boundary = cv2.dilate(m, kernel) != cv2.erode(m, kernel)
    flip = boundary & (rng.random(m.shape) < 0.3)
    return np.where(flip, 1 - m, m).astype(bool)


def noisy_rgb(rgb: np.ndarray, rng: np.random.Generator, blur_sigma: float = 0.7,
              sigma_8bit: float = 2.0) -> np.ndarray:
    """Mild Gaussian blur and additive noise on float RGB in [0, 1]."""
    blurred = cv2.GaussianBlur(rgb, (0, 0), blur_sigma)
    noise = rng.normal(scale=sigma_8bit / 255.0, size=rgb.shape).astype(np.float32)
    return np.clip(blurred + noise, 0.0, 1.0)
