"""2D correspondences between a keyframe and the current frame.

* ``track_points`` — the query-point tracker (TAP role): pyramidal Lucas–Kanade from the keyframe to
  the current frame, started from a motion-predicted position, with a forward–backward check.
* ``match_dense`` — the detector-free matcher (LoFTR role): DIS optical flow on a grid inside the
  keyframe mask, with a forward–backward check.
* ``match_descriptors`` — SIFT descriptor matching with Lowe's ratio test (re-localisation).
"""

from __future__ import annotations

import cv2
import numpy as np

from gtr.tracking.features import mask_bbox

LK_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)


def track_points(ref: np.ndarray, cur: np.ndarray, ref_points: np.ndarray, init_points: np.ndarray | None = None,
                 window: int = 21, levels: int = 3, fb_threshold_px: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Track ``ref_points`` [N, 2] from image ``ref`` into ``cur``; returns (points [N, 2], ok [N] bool)."""
    if len(ref_points) == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, bool)
    p0 = ref_points.astype(np.float32).reshape(-1, 1, 2)
    flags = 0
    p1 = None
    if init_points is not None:
        p1 = init_points.astype(np.float32).reshape(-1, 1, 2).copy()
        flags = cv2.OPTFLOW_USE_INITIAL_FLOW
    size = (window, window)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(ref, cur, p0, p1, winSize=size, maxLevel=levels, criteria=LK_CRITERIA,
                                          flags=flags)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(cur, ref, p1, p0.copy(), winSize=size, maxLevel=levels,
                                            criteria=LK_CRITERIA, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    fb_error = np.linalg.norm(back.reshape(-1, 2) - ref_points.reshape(-1, 2), axis=1)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb_error < fb_threshold_px)
    h, w = cur.shape[:2]
    p1 = p1.reshape(-1, 2)
    ok &= (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
    return p1, ok


class DenseMatcher:
    """DIS optical flow (OpenCV) between crops around the keyframe mask, sampled on a grid."""

    def __init__(self, step_px: int = 6, fb_threshold_px: float = 1.0, margin_px: int = 40):
        self.flow = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        self.step = step_px
        self.fb_threshold = fb_threshold_px
        self.margin = margin_px

    def match(self, ref: np.ndarray, cur: np.ndarray, ref_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ref_points [N, 2], cur_points [N, 2]) of grid points inside ``ref_mask`` that pass the check."""
        box = mask_bbox(ref_mask, margin=self.margin)
        if box is None:
            return np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32)
        x0, y0, x1, y1 = box
        a = np.ascontiguousarray(ref[y0:y1, x0:x1])
        b = np.ascontiguousarray(cur[y0:y1, x0:x1])
        forward = self.flow.calc(a, b, None)
        backward = self.flow.calc(b, a, None)
        vs, us = np.mgrid[0:y1 - y0:self.step, 0:x1 - x0:self.step]
        us, vs = us.ravel(), vs.ravel()
        inside = ref_mask[vs + y0, us + x0] > 0
        us, vs = us[inside], vs[inside]
        f = forward[vs, us]
        tu, tv = us + f[:, 0], vs + f[:, 1]
        valid = (tu >= 0) & (tu <= x1 - x0 - 1) & (tv >= 0) & (tv <= y1 - y0 - 1)
        bu = np.clip(np.round(tu).astype(int), 0, x1 - x0 - 1)
        bv = np.clip(np.round(tv).astype(int), 0, y1 - y0 - 1)
        fb = np.linalg.norm(f + backward[bv, bu], axis=1)
        ok = valid & (fb < self.fb_threshold)
        ref_pts = np.stack([us[ok] + x0, vs[ok] + y0], axis=1).astype(np.float32)
        cur_pts = np.stack([tu[ok] + x0, tv[ok] + y0], axis=1).astype(np.float32)
        return ref_pts, cur_pts


def match_descriptors(desc_a: np.ndarray, desc_b: np.ndarray, ratio: float = 0.8) -> np.ndarray:
    """[M, 2] index pairs (a, b) passing Lowe's ratio test (brute force, L2)."""
    if len(desc_a) < 2 or len(desc_b) < 2:
        return np.zeros((0, 2), np.int64)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    pairs = [(m.queryIdx, m.trainIdx) for m, n in matcher.knnMatch(desc_a, desc_b, k=2)
             if m.distance < ratio * n.distance]
    return np.array(pairs, np.int64).reshape(-1, 2)
