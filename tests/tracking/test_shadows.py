"""Lighting changes between a keyframe and a frame: a moving shadow is found, a change of print is not."""

from __future__ import annotations

import numpy as np

from gtr.tracking.shadows import lighting_changes

K = np.array([[300.0, 0, 80], [0, 300.0, 60], [0, 0, 1]])


def _plane(h: int = 120, w: int = 160) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[:] = (40, 120, 200)
    rgb[:, 60:100] = (200, 60, 40)  # a red band in the print
    rgb = np.clip(rgb + rng.normal(0, 2, rgb.shape), 0, 255).astype(np.uint8)
    depth = np.full((h, w), 0.5, np.float32)
    mask = np.zeros((h, w), bool)
    mask[20:100, 30:130] = True
    return rgb, depth, mask


def test_a_shadow_is_found_and_grown_and_a_changed_print_is_not():
    kf_rgb, depth, mask = _plane()
    frame = kf_rgb.copy()
    frame[40:80, 40:70] = (frame[40:80, 40:70] * 0.45).astype(np.uint8)      # a cast shadow: darker, same colour
    frame[30:50, 100:120] = (200, 200, 40)                                   # the print changed: another colour
    changed = lighting_changes(frame, depth, mask, kf_rgb, mask, K, np.eye(4), dilate_px=0)
    assert changed[40:80, 40:70].mean() > 0.98
    assert not changed[30:50, 100:120].any() and not changed[~mask].any()
    assert changed.sum() < 1.05 * 40 * 30  # nothing else (the sensor noise stays below the ratio)
    grown = lighting_changes(frame, depth, mask, kf_rgb, mask, K, np.eye(4), dilate_px=4)
    assert grown[36:84, 50:60].all() and grown[55:65, 36:74].all() and not grown[:34].any()


def test_the_keyframe_is_compared_at_the_same_surface_point():
    """With a motion, the frame's pixel is compared with the keyframe pixel the surface point came from."""
    kf_rgb, depth, mask = _plane()
    shift = np.eye(4)
    shift[0, 3] = 0.5 * 10 / 300.0  # 10 px to the right at 0.5 m
    frame = np.roll(kf_rgb, 10, axis=1)
    moved_mask = np.roll(mask, 10, axis=1)
    assert not lighting_changes(frame, depth, moved_mask, kf_rgb, mask, K, shift, dilate_px=0).any()
    # Compared in place instead (no motion), the band edges move and are colour changes, not shadows: still none.
    assert lighting_changes(frame, depth, moved_mask, kf_rgb, mask, K, np.eye(4), dilate_px=0).sum() == 0
