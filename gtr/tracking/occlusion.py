"""Object and occluder masks for a frame without a given mask (first-mask-only tracking).

The fused object model is rendered as a depth map at the predicted pose (OpenCV camera, metres). An
observed pixel is *occluder* where its depth lies clearly in front of that surface (a hand, a gripper),
together with everything depth-connected to it that lies in front of the whole object; it is *object*
where its depth agrees with the model surface, or, in a band around the model's silhouette (motion and
newly seen surface), continues it. The object mask is never grown into the occluder, and pixels on the
support plane (the table the object stands on, fitted outside the silhouette) are not object.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from gtr.geometry import backproject, dominant_planes, subsample, transform_points


@dataclass(frozen=True)
class PropagationConfig:
    """Thresholds of :func:`propagate_masks` (metres, pixels)."""

    grow_px: int = 12                   # band around the model silhouette the object may move / grow into
    surface_tol_m: float = 0.05         # object: at most this far behind the farthest model surface around it
    occluder_margin_m: float = 0.015    # occluder: observed depth this much in front of the model surface
    occluder_min_px: int = 30           # smaller in-front blobs are noise, not an occluder
    occluder_clearance_px: int = 0      # object pixels kept this far from the occluder (0: only off it)
    plane_tol_m: float = 0.005          # support plane: pixels within this of it are not object
    plane_min_share: float = 0.2        # ... the plane holds this share of a ring around the first mask
    plane_ring_px: int = 30             # ... ring width outside the band
    support_gap_m: float = 0.1          # ... and the object lies on one side of it, at most this far (0.03 until
                                        # session 34: a box 42 mm above its table got no plane, dev s1006)
    edge_step_m: float = 0.01           # the occluder region does not grow across depth steps above this
    keep_component_share: float = 0.05  # object components this share of the largest (a finger splits it)


@dataclass
class PropagatedMasks:
    """[H, W] bool masks: ``object`` (visible object pixels), ``occluder`` (in front of the object) and
    ``expected`` (where the model says the object is at the predicted pose, hidden or not)."""

    object: np.ndarray
    occluder: np.ndarray
    expected: np.ndarray

    @property
    def hidden_px(self) -> int:
        """Pixels of the expected silhouette covered by the occluder."""
        return int(np.count_nonzero(self.expected & self.occluder))

    @property
    def hidden_share(self) -> float:
        """Share of the expected silhouette covered by the occluder (0 = unoccluded)."""
        total = np.count_nonzero(self.expected)
        return self.hidden_px / total if total else 0.0


def render_model_depth(points_cam: np.ndarray, K: np.ndarray, shape: tuple[int, int], spacing_m: float
                       ) -> np.ndarray:
    """[H, W] float32 depth (metres, inf = no model) of the nearest model point (camera frame, z > 0)
    per pixel, the gaps between points (``spacing_m`` apart) closed by a minimum filter of their
    projected size."""
    h, w = shape
    points = points_cam
    near = np.full((h, w), np.inf, np.float32)
    if len(points) == 0:
        return near
    u = np.round(points[:, 0] / points[:, 2] * K[0, 0] + K[0, 2]).astype(int)
    v = np.round(points[:, 1] / points[:, 2] * K[1, 1] + K[1, 2]).astype(int)
    keep = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    np.minimum.at(near, (v[keep], u[keep]), points[keep, 2].astype(np.float32))
    if not keep.any():
        return near
    radius = int(np.ceil(spacing_m * K[0, 0] / float(np.median(points[keep, 2]))))
    return cv2.erode(near, _disc(radius), borderType=cv2.BORDER_REPLICATE)  # min filter over the gaps


def find_support_plane(depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray,
                       cfg: PropagationConfig = PropagationConfig()) -> np.ndarray | None:
    """(n, d) of the plane n·x + d = 0 (camera frame, metres) the object stands on, from a frame and its
    object mask: of the (up to three) dominant planes in a ring around the mask, each holding at least
    ``plane_min_share`` of it, the nearest one that every object point lies on one side of, within
    ``support_gap_m``; None when there is none (an object held far from any surface). The camera is
    static, so one frame's plane holds for the sequence. Without a plane nothing keeps the table out of a
    propagated mask: it grows by the band every frame and the model with it (development box s1006 behind
    the hand, 42 mm above the table where the tilt has not lowered it: mask IoU 1.00 → 0.12 by frame 64, 30
    s per frame)."""
    inner = dilate_mask(mask, cfg.grow_px)
    ring = dilate_mask(inner, cfg.plane_ring_px) & ~inner & (depth_m > 0)
    ring_points = subsample(backproject(depth_m, K, ring), 4000)
    object_points = subsample(backproject(depth_m, K, mask), 2000)
    if len(ring_points) < 200 or len(object_points) < 20:
        return None
    rng = np.random.default_rng(0)   # the same frame, the same plane, whatever ran before in the process
    best, best_gap = None, np.inf
    for plane in dominant_planes(ring_points, cfg.plane_tol_m, cfg.plane_min_share, rng):
        side = object_points @ plane[:3] + plane[3]
        if np.median(side) < 0:
            side = -side
        if np.mean(side > -cfg.plane_tol_m) > 0.98 and side.min() < cfg.support_gap_m and side.min() < best_gap:
            best, best_gap = plane, float(side.min())
    return best


def _plane_distance(depth_m: np.ndarray, K: np.ndarray, plane: np.ndarray, region: np.ndarray) -> np.ndarray:
    """[H, W] |distance| (metres) of each region pixel's 3D point to the plane (inf outside the region)."""
    out = np.full(depth_m.shape, np.inf, np.float32)
    region = region & (depth_m > 0)
    out[region] = np.abs(backproject(depth_m, K, region) @ plane[:3] + plane[3]) / np.linalg.norm(plane[:3])
    return out


def propagate_masks(depth_m: np.ndarray, K: np.ndarray, points_obj: np.ndarray, ob_in_cam: np.ndarray,
                    spacing_m: float, cfg: PropagationConfig = PropagationConfig(),
                    support_plane: np.ndarray | None = None, occluder_given: np.ndarray | None = None
                    ) -> PropagatedMasks:
    """Object and occluder masks of a frame from the model (object-frame points ``points_obj``, about
    ``spacing_m`` apart) at the predicted pose ``ob_in_cam``. Pixels within ``plane_tol_m`` of
    ``support_plane`` (:func:`find_support_plane`) are never object; ``occluder_given`` (e.g. a hand
    mask) is added to the occluder found from depth. The occluder is looked for within
    ``grow_px + plane_ring_px`` of the model's silhouette."""
    h, w = depth_m.shape
    full = np.zeros((h, w), bool)
    result = PropagatedMasks(full, full.copy(), full.copy())
    points = transform_points(ob_in_cam, points_obj)
    points = points[points[:, 2] > 1e-3]
    roi = _region_of_interest(points, K, (h, w), cfg.grow_px + cfg.plane_ring_px)
    if roi is not None:
        (y0, y1), (x0, x1) = roi
        crop_K = K.copy()
        crop_K[0, 2] -= x0
        crop_K[1, 2] -= y0
        crop = _propagate_in(depth_m[y0:y1, x0:x1].astype(np.float32), crop_K, points, spacing_m, cfg,
                             support_plane)
        for whole, part in zip((result.object, result.occluder, result.expected), crop):
            whole[y0:y1, x0:x1] = part
    if occluder_given is not None:
        result.occluder |= occluder_given
        result.object &= ~occluder_given
    return result


def _region_of_interest(points: np.ndarray, K: np.ndarray, shape: tuple[int, int], margin_px: int
                        ) -> tuple[tuple[int, int], tuple[int, int]] | None:
    """((y0, y1), (x0, x1)): the projected bounding box of camera-frame points (z > 0) grown by
    ``margin_px``, clipped to the image; None when no point projects into it."""
    if len(points) == 0:
        return None
    u = points[:, 0] / points[:, 2] * K[0, 0] + K[0, 2]
    v = points[:, 1] / points[:, 2] * K[1, 1] + K[1, 2]
    inside = (u >= 0) & (u < shape[1]) & (v >= 0) & (v < shape[0])
    if not inside.any():
        return None
    u, v = u[inside], v[inside]
    x0, x1 = max(int(u.min()) - margin_px, 0), min(int(np.ceil(u.max())) + margin_px + 1, shape[1])
    y0, y1 = max(int(v.min()) - margin_px, 0), min(int(np.ceil(v.max())) + margin_px + 1, shape[0])
    return (y0, y1), (x0, x1)


def _propagate_in(depth_m: np.ndarray, K: np.ndarray, points_cam: np.ndarray, spacing_m: float,
                  cfg: PropagationConfig, support_plane: np.ndarray | None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(object, occluder, expected) masks of one image region (``K`` is the region's intrinsics)."""
    model = render_model_depth(points_cam, K, depth_m.shape, spacing_m)
    expected = np.isfinite(model)
    if not expected.any():
        return expected, expected.copy(), expected.copy()
    band = dilate_mask(expected, cfg.grow_px)
    kernel = np.ones((2 * cfg.grow_px + 1, 2 * cfg.grow_px + 1), np.uint8)  # square: separable, fast
    finite = np.where(expected, model, 1e3).astype(np.float32)
    near = -cv2.dilate(-finite, kernel, borderType=cv2.BORDER_REPLICATE)  # nearest model depth around
    far = cv2.dilate(np.where(expected, model, 0).astype(np.float32), kernel, borderType=cv2.BORDER_REPLICATE)
    valid = depth_m > 0
    # In front of the nearest model surface around it (not the model pixel itself: a misaligned edge of
    # the object's own parts is no occluder).
    in_front = band & valid & (depth_m < near - cfg.occluder_margin_m)
    occluder = _occluder_region(depth_m, valid, in_front, float(model[expected].min()), cfg)
    # Not behind the farthest model surface around it (a small pose error moves a surface seen at a
    # grazing angle by centimetres in depth: the pixel's own model depth is too strict a test).
    candidate = band & valid & ~in_front & (depth_m <= far + cfg.surface_tol_m)
    if support_plane is not None:  # the table: never object (nor, once fused, part of the model)
        candidate &= ~(_plane_distance(depth_m, K, support_plane, candidate) < cfg.plane_tol_m)
    candidate &= ~dilate_mask(occluder, cfg.occluder_clearance_px)  # radius 0: the occluder itself
    return _components_on_model(candidate, expected, cfg), occluder, expected


def _disc(radius_px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))


def dilate_mask(mask: np.ndarray, radius_px: int) -> np.ndarray:
    """Binary dilation by a disc of ``radius_px`` (a distance transform: one pass whatever the radius);
    outside the image counts as empty."""
    if not mask.any():
        return np.zeros_like(mask, bool)
    return cv2.distanceTransform((~mask.astype(bool)).astype(np.uint8), cv2.DIST_L2, 3) <= radius_px


def _occluder_region(depth_m: np.ndarray, valid: np.ndarray, seeds: np.ndarray, nearest_model_m: float,
                     cfg: PropagationConfig) -> np.ndarray:
    """The seeds (pixels clearly in front of the model) and every pixel depth-connected to them that lies
    in front of the whole object; seed blobs under ``occluder_min_px`` are dropped."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(seeds.astype(np.uint8), connectivity=8)
    big = np.zeros(count, bool)
    big[1:] = stats[1:, cv2.CC_STAT_AREA] >= cfg.occluder_min_px
    seeds = big[labels]
    if not seeds.any():
        return seeds
    square = np.ones((3, 3), np.uint8)
    step = cv2.dilate(depth_m, square, borderType=cv2.BORDER_REPLICATE) - \
        cv2.erode(depth_m, square, borderType=cv2.BORDER_REPLICATE)
    front = valid & (depth_m < nearest_model_m - cfg.occluder_margin_m) & (step < cfg.edge_step_m)
    count, labels = cv2.connectedComponents((front | seeds).astype(np.uint8), connectivity=8)
    touched = np.unique(labels[seeds])
    return np.isin(labels, touched[touched > 0]) | seeds


def _components_on_model(candidate: np.ndarray, expected: np.ndarray, cfg: PropagationConfig) -> np.ndarray:
    """The candidate's connected components that overlap the expected silhouette and hold at least
    ``keep_component_share`` of the largest such component (an occluder may split the object)."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(candidate.astype(np.uint8), connectivity=8)
    if count <= 1:
        return candidate
    on_model = np.bincount(labels[expected & candidate], minlength=count)
    area = np.where(on_model > 0, stats[:, cv2.CC_STAT_AREA], 0)
    area[0] = 0
    if area.max() == 0:
        return np.zeros_like(candidate)
    keep = area >= cfg.keep_component_share * area.max()
    keep[0] = False
    return keep[labels]
