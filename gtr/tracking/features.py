"""Image features for tracking: SIFT query points, informativeness filters, appearance complexity.

Trap (README "How the tracker works"): on a spinning axis-symmetric object under a fixed light, features on
rotation-invariant texture (stripes, rims) and at the silhouette do not move in the image, and a
consensus solver would vote for "no rotation". ``informative_points`` removes them: points near the
silhouette, and points whose local structure tensor is nearly rank one (an edge, whose motion along
the edge is unobservable — the aperture problem). Tracking runs on locally normalised images
(``local_normalise``: mean and contrast removed at a few pixels' scale) so that smooth shading, which
stays put in the image while the object turns, does not drag the tracker.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from gtr.tracking.direct import photometric_image


def to_gray(rgb: np.ndarray) -> np.ndarray:
    """[H, W] uint8 luminance of an RGB image."""
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def high_pass(gray: np.ndarray, sigma_px: float = 3.0) -> np.ndarray:
    """I − GaussianBlur(I, σ) as uint8 centred at 128: keeps texture, removes smooth shading."""
    blurred = cv2.GaussianBlur(gray, (0, 0), sigma_px)
    return cv2.addWeighted(gray, 1.0, blurred, -1.0, 128.0)


def local_normalise(gray: np.ndarray, sigma_px: float = 2.0, gain: float = 40.0) -> np.ndarray:
    """(I − μ_σ) / σ_σ as uint8 centred at 128: removes smooth shading, additive and multiplicative."""
    return np.clip(photometric_image(gray, sigma_px) * gain + 128.0, 0, 255).astype(np.uint8)


def mask_bbox(mask: np.ndarray, margin: int = 0) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1), end-exclusive, of the mask's pixels grown by ``margin``; None if empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    h, w = mask.shape
    return (max(int(xs.min()) - margin, 0), max(int(ys.min()) - margin, 0),
            min(int(xs.max()) + 1 + margin, w), min(int(ys.max()) + 1 + margin, h))


class Keypoints:
    """Pixel positions [N, 2] float32 (u, v) and SIFT descriptors [N, 128] float32.

    The descriptors may be computed lazily (``describe``: a callable returning them), on first access of
    ``descriptors``: only keyframes and re-localised frames read them, and detection alone is what the
    appearance test needs.
    """

    def __init__(self, points: np.ndarray, descriptors: np.ndarray | None = None,
                 describe: Callable[[], np.ndarray] | None = None):
        if descriptors is None and describe is None:
            raise ValueError("Keypoints needs descriptors or a way to compute them")
        self.points = points
        self._descriptors = descriptors
        self._describe = describe

    @property
    def descriptors(self) -> np.ndarray:
        if self._descriptors is None:
            self._descriptors = self._describe()
            self._describe = None
        return self._descriptors

    @staticmethod
    def empty() -> "Keypoints":
        return Keypoints(np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32))

    def __len__(self) -> int:
        return len(self.points)

    def subset(self, keep: np.ndarray) -> "Keypoints":
        return Keypoints(self.points[keep], self.descriptors[keep])


class SiftDetector:
    """OpenCV SIFT on the mask's bounding-box crop (full-image coordinates returned); descriptors on demand."""

    def __init__(self, max_points: int = 1000, contrast_threshold: float = 0.02):
        self.sift = cv2.SIFT_create(nfeatures=max_points, contrastThreshold=contrast_threshold)

    def detect(self, gray: np.ndarray, mask: np.ndarray) -> Keypoints:
        box = mask_bbox(mask, margin=8)
        if box is None:
            return Keypoints.empty()
        x0, y0, x1, y1 = box
        crop = gray[y0:y1, x0:x1].copy()
        crop_mask = (mask[y0:y1, x0:x1] > 0).astype(np.uint8) * 255
        keypoints = self.sift.detect(crop, crop_mask)
        if not keypoints:
            return Keypoints.empty()
        points = np.array([kp.pt for kp in keypoints], np.float32) + np.array([x0, y0], np.float32)

        def describe() -> np.ndarray:
            described, descriptors = self.sift.compute(crop, keypoints)
            if len(described) != len(keypoints) or any(a.pt != b.pt for a, b in zip(described, keypoints)):
                # compute() dropped or moved a keypoint: the joint call, whose keypoints detect() matches
                _, descriptors = self.sift.detectAndCompute(crop, crop_mask)
            return descriptors.astype(np.float32)

        return Keypoints(points, describe=describe)


def corner_points(gray: np.ndarray, mask: np.ndarray, max_points: int = 400, min_distance_px: float = 5.0,
                  quality: float = 0.01) -> np.ndarray:
    """[N, 2] float32 Shi–Tomasi corners inside the mask (extra query points for the tracker)."""
    box = mask_bbox(mask, margin=0)
    if box is None:
        return np.zeros((0, 2), np.float32)
    x0, y0, x1, y1 = box
    found = cv2.goodFeaturesToTrack(gray[y0:y1, x0:x1], max_points, quality, min_distance_px,
                                    mask=(mask[y0:y1, x0:x1] > 0).astype(np.uint8) * 255, blockSize=5)
    if found is None:
        return np.zeros((0, 2), np.float32)
    return found.reshape(-1, 2).astype(np.float32) + np.array([x0, y0], np.float32)


def appearance_complexity(points: np.ndarray, mask: np.ndarray, margin_px: float = 6.0) -> float:
    """SIFT keypoints per 1000 masked pixels, counting only the object's interior.

    Keypoints within ``margin_px`` of the silhouette respond to the object/background edge, not to
    the object's texture, so both they and that rim of the mask are left out.
    """
    inside = cv2.distanceTransform((mask > 0).astype(np.uint8), cv2.DIST_L2, 5) >= margin_px
    area = int(np.count_nonzero(inside))
    if area == 0 or len(points) == 0:
        return 0.0
    h, w = mask.shape
    u = np.clip(np.round(points[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.round(points[:, 1]).astype(int), 0, h - 1)
    return 1000.0 * int(np.count_nonzero(inside[v, u])) / area


def informative_points(points: np.ndarray, gray: np.ndarray, mask: np.ndarray, min_silhouette_px: float = 6.0,
                       min_eigen_ratio: float = 0.15, window: int = 7) -> np.ndarray:
    """[N] bool: points far enough inside the silhouette whose structure tensor is not edge-like.

    The ratio λ_min / λ_max of the local gradient structure tensor is ~0 on a straight edge or stripe
    (motion along it is invisible) and large at a true corner or blob.
    """
    if len(points) == 0:
        return np.zeros(0, bool)
    h, w = mask.shape
    u = np.clip(np.round(points[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.round(points[:, 1]).astype(int), 0, h - 1)
    inside = cv2.distanceTransform((mask > 0).astype(np.uint8), cv2.DIST_L2, 5)
    keep = inside[v, u] >= min_silhouette_px
    box = mask_bbox(mask, margin=window)
    x0, y0, x1, y1 = box
    eig = cv2.cornerEigenValsAndVecs(gray[y0:y1, x0:x1], window, 3)
    l1, l2 = eig[..., 0], eig[..., 1]
    ratio = np.minimum(l1, l2) / np.maximum(np.maximum(l1, l2), 1e-9)
    uu = np.clip(u - x0, 0, x1 - x0 - 1)
    vv = np.clip(v - y0, 0, y1 - y0 - 1)
    return keep & (ratio[vv, uu] >= min_eigen_ratio)


def structure_tensors(gray: np.ndarray, points: np.ndarray, window: int = 7) -> np.ndarray:
    """[N, 3] local gradient structure tensors (Sxx, Sxy, Syy) at pixel positions [N, 2]."""
    if len(points) == 0:
        return np.zeros((0, 3), np.float32)
    g = gray.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    h, w = gray.shape
    u = np.clip(np.round(points[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.round(points[:, 1]).astype(int), 0, h - 1)
    r = window // 2
    out = np.empty((len(points), 3), np.float32)
    for i, (x, y) in enumerate(zip(u, v)):
        px = gx[max(y - r, 0):y + r + 1, max(x - r, 0):x + r + 1]
        py = gy[max(y - r, 0):y + r + 1, max(x - r, 0):x + r + 1]
        out[i] = ((px * px).sum(), (px * py).sum(), (py * py).sum())
    return out


def motion_information(tensors: np.ndarray, displacement: np.ndarray, min_motion_px: float = 0.5) -> np.ndarray:
    """[N] share of a point's texture gradient energy along its predicted image motion, in [0, 1].

    A point on a stripe or rim moving along the stripe scores ~0: the image cannot see that motion,
    so its track is no evidence (the aperture problem). Points predicted to move less than
    ``min_motion_px`` score 1 (no motion hypothesis to test against).
    """
    norm = np.linalg.norm(displacement, axis=1)
    d = displacement / np.maximum(norm, 1e-9)[:, None]
    along = tensors[:, 0] * d[:, 0] ** 2 + 2 * tensors[:, 1] * d[:, 0] * d[:, 1] + tensors[:, 2] * d[:, 1] ** 2
    total = tensors[:, 0] + tensors[:, 2]
    share = along / np.maximum(total, 1e-9)
    return np.where(norm < min_motion_px, 1.0, share)
