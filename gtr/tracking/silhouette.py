"""Silhouette consistency: does the fused model, placed at a pose, stay inside the object's given mask?

Where neither the geometry nor the texture can see a motion — a box seen face-on slides along its
stripes: the front and top faces are planes that contain the slide, and the stripes have no gradient
along it — the object's outline still can: the model's projection leaves the mask on one side. The
fused model holds only surfaces the keyframes saw, so at the true pose every model point projects
inside the object's silhouette (or behind an occluder in front of it).
"""

from __future__ import annotations

import numpy as np

from gtr.geometry import project, transform_points
from gtr.tracking.occlusion import dilate_mask


def allowed_region(mask: np.ndarray, occluder: np.ndarray | None, tolerance_px: int) -> np.ndarray:
    """[H, W] bool: where a model point may project — the object's mask or an occluder in front of it,
    grown by ``tolerance_px`` (mask and depth noise)."""
    region = mask.astype(bool)
    if occluder is not None:
        region = region | occluder.astype(bool)
    return dilate_mask(region, tolerance_px)


def outside_share(points_obj: np.ndarray, ob_in_cam: np.ndarray, K: np.ndarray, allowed: np.ndarray) -> float:
    """Share of the model points (object frame, metres) in front of the camera and inside the image that
    project outside ``allowed`` at ``ob_in_cam``; 0 when none projects into the image."""
    cam = transform_points(ob_in_cam, points_obj)
    cam = cam[cam[:, 2] > 1e-3]
    if not len(cam):
        return 0.0
    px = np.round(project(cam, K)).astype(np.int64)
    h, w = allowed.shape
    inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    if not inside.any():
        return 0.0
    px = px[inside]
    return float(np.mean(~allowed[px[:, 1], px[:, 0]]))
