"""Joint photometric + geometric pose refinement (Gauss–Newton over one 6-DoF pose).

Two kinds of residual constrain the current frame's pose ``ob_in_cam``:

* photometric — keyframe pixels with strong gradients, lifted with the keyframe depth and warped
  into the current frame through the candidate pose, compared in a locally normalised intensity
  space (shading does not turn with the object, so raw intensities would vote for "no motion";
  README "How the tracker works", step 5). The warp is exact (per-pixel depth), so unlike patch tracking it has no
  foreshortening bias on curved surfaces;
* geometric — point-to-plane distances of the frame's points to the fused keyframe model, on the
  correspondences found by ICP.

Each kind is weighted by its own noise level, so each decides the directions it constrains: the
spin of a can about its axis comes from its print, the rest from its shape. Perturbations are
left-multiplied in the camera frame: P' = exp(ξ) · P with ξ = (ω, v).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from gtr.geometry import invert_pose, transform_points
from gtr.lie import se3_exp, se3_log, skew
from gtr.lm import Linearisation, levenberg_marquardt, robust_weights

HUBER_K = 1.345  # Huber threshold in robust σ (95 % efficiency under Gaussian noise)


@dataclass
class PhotometricTarget:
    """Sampled keyframe pixels [M, 2] (u, v) with camera-frame points [M, 3] (keyframe camera), the
    keyframe's locally normalised image and its pose."""

    pixels: np.ndarray
    points_cam: np.ndarray
    image: np.ndarray
    kf_ob_in_cam: np.ndarray

    def intensities(self, blur_sigma_px: float) -> np.ndarray:
        """[M] keyframe intensities at the sampled pixels, after a Gaussian blur of σ (0 = none)."""
        image = cv2.GaussianBlur(self.image, (0, 0), blur_sigma_px) if blur_sigma_px > 0 else self.image
        return image[self.pixels[:, 1], self.pixels[:, 0]]

    def __len__(self) -> int:
        return len(self.points_cam)


@dataclass
class GeometricTarget:
    """ICP correspondences: current-frame points [G, 3] (camera), model points and normals (object)."""

    points_cam: np.ndarray
    model_points: np.ndarray
    model_normals: np.ndarray


@dataclass
class AlignResult:
    ob_in_cam: np.ndarray
    iterations: int
    photometric_rmse: float
    geometric_rmse_m: float
    information: np.ndarray   # [6, 6] at the solution, (ω, v) in the camera frame


def photometric_image(gray: np.ndarray, sigma_px: float = 2.0) -> np.ndarray:
    """Locally normalised float32 intensity: (I − μ) / σ over a Gaussian window."""
    image = gray.astype(np.float32)
    mean = cv2.GaussianBlur(image, (0, 0), sigma_px)
    std = np.sqrt(cv2.GaussianBlur((image - mean) ** 2, (0, 0), sigma_px)) + 2.0
    return (image - mean) / std


def sample_target(image: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, K: np.ndarray, kf_ob_in_cam: np.ndarray,
                  max_points: int = 3000, erode_px: int = 4, max_depth_step_m: float = 0.004, seed: int = 0
                  ) -> PhotometricTarget:
    """Keyframe pixels with the strongest gradients inside the (eroded) mask, away from depth edges."""
    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=erode_px) > 0
    depth = depth_m.astype(np.float32)
    step = cv2.dilate(depth, np.ones((3, 3), np.uint8)) - cv2.erode(np.where(depth > 0, depth, 1e3), np.ones((3, 3),
                                                                                                         np.uint8))
    gx = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=3)
    magnitude = np.hypot(gx, gy)
    candidates = inner & (depth > 0) & (step < max_depth_step_m)
    v, u = np.nonzero(candidates)
    if len(u) == 0:
        return PhotometricTarget(np.zeros((0, 2), np.int64), np.zeros((0, 3)), image, kf_ob_in_cam)
    strength = magnitude[v, u]
    keep = strength >= np.percentile(strength, 50)
    u, v = u[keep], v[keep]
    if len(u) > max_points:
        pick = np.sort(np.random.default_rng(seed).choice(len(u), max_points, replace=False))
        u, v = u[pick], v[pick]
    z = depth[v, u].astype(np.float64)
    points = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    return PhotometricTarget(np.stack([u, v], axis=1), points, image, kf_ob_in_cam.copy())


def drop_static_samples(target: PhotometricTarget, image: np.ndarray, tolerance: float, blur_px: float = 1.0
                        ) -> PhotometricTarget:
    """The target without samples whose intensity the current frame repeats at the same pixel.

    Appearance fixed to the camera — specular highlights, cast shadows, the shading terminator, the
    silhouette — looks the same in both images however the object turned, so its samples vote for "no
    motion"; where the print moved, the pixel changed. Compared in the locally normalised space of
    ``image`` (the current frame, ``photometric_image``) after a blur of ``blur_px``; ``tolerance`` in
    those units."""
    if len(target) == 0:
        return target
    current = cv2.GaussianBlur(image, (0, 0), blur_px)
    keyframe = cv2.GaussianBlur(target.image, (0, 0), blur_px)
    u, v = target.pixels[:, 0], target.pixels[:, 1]
    changed = np.abs(current[v, u] - keyframe[v, u]) >= tolerance
    return PhotometricTarget(target.pixels[changed], target.points_cam[changed], target.image, target.kf_ob_in_cam)


def _bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return cv2.remap(image, u.astype(np.float32).reshape(1, -1), v.astype(np.float32).reshape(1, -1),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel()


def photometric_terms(pose: np.ndarray, target: PhotometricTarget, target_intensity: np.ndarray, image: np.ndarray,
                      grad_x: np.ndarray, grad_y: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Residuals [M'] and Jacobians [M', 6] of the photometric term at ``pose`` (visible points only)."""
    h, w = image.shape
    points = transform_points(pose @ invert_pose(target.kf_ob_in_cam), target.points_cam)
    z = points[:, 2]
    safe = np.maximum(z, 1e-6)
    u = K[0, 0] * points[:, 0] / safe + K[0, 2]
    v = K[1, 1] * points[:, 1] / safe + K[1, 2]
    visible = (z > 1e-3) & (u >= 1) & (u < w - 2) & (v >= 1) & (v < h - 2)
    points, u, v, z = points[visible], u[visible], v[visible], z[visible]
    residual = _bilinear(image, u, v) - target_intensity[visible]
    gx, gy = _bilinear(grad_x, u, v), _bilinear(grad_y, u, v)
    du = np.stack([K[0, 0] / z, np.zeros_like(z), -K[0, 0] * points[:, 0] / z ** 2], 1)
    dv = np.stack([np.zeros_like(z), K[1, 1] / z, -K[1, 1] * points[:, 1] / z ** 2], 1)
    d_image = gx[:, None] * du + gy[:, None] * dv                      # dI/dY [M, 3]
    jac = np.concatenate([np.einsum("ni,nij->nj", d_image, _minus_skew(points)), d_image], axis=1)
    return residual, jac


def geometric_terms(pose: np.ndarray, target: GeometricTarget) -> tuple[np.ndarray, np.ndarray]:
    """Point-to-plane residuals [G] (metres) r = nᵀ(P⁻¹c − q) and their Jacobians [G, 6].

    With P' = exp(ξ)·P, P'⁻¹c ≈ P⁻¹(c − ω×c − v), so ∂r/∂ω = −(c × n_c) and ∂r/∂v = −n_c,
    n_c = R·n being the model normal in the camera frame.
    """
    rot, trans = pose[:3, :3], pose[:3, 3]
    in_obj = (target.points_cam - trans) @ rot
    residual = ((in_obj - target.model_points) * target.model_normals).sum(axis=1)
    normals_cam = target.model_normals @ rot.T
    jac = np.concatenate([-np.cross(target.points_cam, normals_cam), -normals_cam], axis=1)
    return residual, jac


def anchor_terms(pose: np.ndarray, start: np.ndarray, anchors_obj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Residuals [3A] (metres) of object points moved away from where ``start`` puts them, and Jacobians:
    with y = P·x, exp(ξ)·y ≈ y + ω×y + v, so ∂/∂ω = −[y]× and ∂/∂v = I."""
    moved = transform_points(pose, anchors_obj)
    residual = (moved - transform_points(start, anchors_obj)).ravel()
    jac = np.concatenate([_minus_skew(moved), np.broadcast_to(np.eye(3), (len(moved), 3, 3))], axis=2)
    return residual, jac.reshape(-1, 6)


def unobservable_anchor(pose: np.ndarray, geometric: GeometricTarget, weight_points: float, sigma_m: float,
                        min_ratio: float = 0.05, min_ratio_translation: float | None = None) -> np.ndarray:
    """6x6 information matrix (left camera-frame tangent [ω, v]) that ties the pose to its start only
    along the directions the point-to-plane geometry does not constrain (a cylinder's spin, a plane's
    slide), as firmly as ``weight_points`` correspondences of noise ``sigma_m`` would.

    Directions are judged in metres: rotation scaled by the points' RMS radius, about a centre. Below
    ``min_ratio`` of the largest eigenvalue of JᵀJ a direction counts as unobserved. The centre is moved
    onto the axis of the weakest rotation-like direction (a can's symmetry axis), so that a spin there is
    a pure rotation in this metric and plain shifts, which the geometry sees, stay free.
    ``min_ratio_translation`` (None: ``min_ratio``) is the bar for translation-like directions: a can's
    slide along its axis is seen by its rim and top, weakly but truly, where its spin is not seen at all.
    """
    to_scaled, blind = _blind_directions(pose, geometric, min_ratio, min_ratio_translation)[:2]
    return (weight_points / sigma_m ** 2) * to_scaled.T @ blind @ blind.T @ to_scaled


def _blind_directions(pose: np.ndarray, geometric: GeometricTarget, min_ratio: float,
                      min_ratio_translation: float | None = None
                      ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """(6x6 scaling to metres, the blind directions [6, k] in that scaling, the weakest rotation-like
    blind direction as (unit axis, a point on it), camera frame, or None): see :func:`unobservable_anchor`."""
    _, jac = geometric_terms(pose, geometric)
    points = geometric.points_cam
    centroid = points.mean(axis=0)
    radius = max(float(np.sqrt(((points - centroid) ** 2).sum(1).mean())), 1e-6)
    information = jac.T @ jac

    def blind_directions(centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        to_scaled = _centred_scaling(centre, radius)  # s = [r ω, v + ω × c]
        from_scaled = np.linalg.inv(to_scaled)
        values, vectors = np.linalg.eigh(from_scaled.T @ information @ from_scaled)
        blind = values < min_ratio * values.max()
        if min_ratio_translation is not None:
            rotation_like = np.linalg.norm(vectors[:3], axis=0) > 0.5
            blind &= rotation_like | (values < min_ratio_translation * values.max())
        return to_scaled, vectors[:, blind]

    to_scaled, blind = blind_directions(centroid)
    axis = None
    if blind.shape[1]:
        rotational = np.linalg.norm(blind[:3], axis=0)
        k = int(np.argmax(rotational))
        if rotational[k] > 0.5:
            omega, v = np.split(np.linalg.solve(to_scaled, blind[:, k]), 2)   # that direction as [ω, v]
            on_axis = np.cross(omega, v) / float(omega @ omega)       # v = c × ω for a rotation about c
            unit = omega / np.linalg.norm(omega)
            centre = on_axis + float((centroid - on_axis) @ unit) * unit
            to_scaled, blind = blind_directions(centre)
            axis = (unit, centre)
    return to_scaled, blind, axis


def blind_rotation_axis(pose: np.ndarray, geometric: GeometricTarget, min_ratio: float = 0.05
                        ) -> tuple[np.ndarray, np.ndarray] | None:
    """The rotation the point-to-plane geometry cannot see (a can's spin about its axis) as (unit axis, a
    point on the axis), camera frame, metres; None when the geometry constrains every rotation."""
    return _blind_directions(pose, geometric, min_ratio)[2]


def spin_informative(pose: np.ndarray, K: np.ndarray, target: PhotometricTarget, axis: tuple[np.ndarray, np.ndarray],
                     share: float = 0.25) -> PhotometricTarget:
    """The samples whose texture sees a spin about ``axis``: the keyframe gradient along the image motion a
    small spin induces, at least ``share`` of the 90th percentile over the samples. Marks that run along the
    spin (stripes, rims, a cylinder's bands) look the same at every angle and would only flatten the scan."""
    from gtr.geometry import make_pose, rotation_about

    if len(target) == 0:
        return target
    direction, point = axis
    rot = rotation_about(direction, np.radians(0.5))
    relative = pose @ invert_pose(target.kf_ob_in_cam)
    before = transform_points(relative, target.points_cam)
    after = transform_points(make_pose(rot, point - rot @ point), before)
    flow = after[:, :2] / np.maximum(after[:, 2:], 1e-6) - before[:, :2] / np.maximum(before[:, 2:], 1e-6)
    flow = flow * np.array([K[0, 0], K[1, 1]])
    gx = cv2.Sobel(target.image, cv2.CV_32F, 1, 0, ksize=3)[target.pixels[:, 1], target.pixels[:, 0]]
    gy = cv2.Sobel(target.image, cv2.CV_32F, 0, 1, ksize=3)[target.pixels[:, 1], target.pixels[:, 0]]
    information = np.abs(gx * flow[:, 0] + gy * flow[:, 1]) / (np.linalg.norm(flow, axis=1) + 1e-9)
    keep = information >= share * np.percentile(information, 90)
    return PhotometricTarget(target.pixels[keep], target.points_cam[keep], target.image, target.kf_ob_in_cam)


def spin_scan(pose: np.ndarray, K: np.ndarray, target: PhotometricTarget, image: np.ndarray,
              axis: tuple[np.ndarray, np.ndarray], range_deg: float, step_deg: float, blur_px: float = 1.0,
              min_gain: float = 0.1, min_distinct: float = 0.3, static_deg: float | None = None,
              exclusion_deg: float = 0.0) -> tuple[np.ndarray, float | None]:
    """Search the rotation about ``axis`` (unit direction, point; camera frame) over ±``range_deg`` for
    the lowest robust photometric cost of ``target`` warped into ``image`` (the frame's locally normalised
    image, blurred by ``blur_px``). A 1-D global search: the spin of a symmetric object has no
    geometric basin and its photometric one is narrow. Returns (pose, angle° applied), angle None when
    there is no answer: the start is kept unless the best angle lowers the cost by ``min_gain`` of the
    start's and lies ``min_distinct`` below the median over the scan (a flat curve — the mark out of
    view, a periodic print — has no answer). With ``exclusion_deg`` > 0 the angles within it of
    ``static_deg`` (where appearance fixed to the camera lines up with the target's keyframe: "no spin")
    are no answer either; the start's own cost still gates the rest."""
    from gtr.geometry import make_pose, rotation_about

    direction, point = axis
    target = spin_informative(pose, K, target, axis)
    if len(target) < 10:
        return pose, None
    blurred = cv2.GaussianBlur(image, (0, 0), blur_px) if blur_px > 0 else image
    grad = np.zeros_like(blurred)
    intensity = target.intensities(blur_px)

    def cost(angle: float) -> float:
        rot = rotation_about(direction, np.radians(angle))
        trial = make_pose(rot, point - rot @ point) @ pose
        r, _ = photometric_terms(trial, target, intensity, blurred, grad, grad, K)
        missing = len(target) - len(r)
        return (float(np.minimum(np.abs(r), 1.5).sum()) + 1.5 * missing) / max(len(target), 1)

    angles = np.arange(-range_deg, range_deg + 1e-9, step_deg)
    costs = np.array([cost(a) for a in angles])
    start = cost(0.0)
    allowed = np.ones(len(angles), bool)
    if static_deg is not None and exclusion_deg > 0:
        allowed = np.abs(angles - static_deg) > exclusion_deg
    best = int(np.argmin(np.where(allowed, costs, np.inf)))
    if costs[best] > (1.0 - min_gain) * start or costs[best] > (1.0 - min_distinct) * float(np.median(costs)):
        return pose, None
    angle = float(angles[best])
    if 0 < best < len(angles) - 1 and allowed[best - 1] and allowed[best + 1]:  # parabola: below the step
        left, mid, right = costs[best - 1], costs[best], costs[best + 1]
        curvature = left - 2 * mid + right
        if curvature > 0:
            angle += 0.5 * step_deg * float(left - right) / float(curvature)
    rot = rotation_about(direction, np.radians(angle))
    return make_pose(rot, point - rot @ point) @ pose, angle


def _centred_scaling(centre: np.ndarray, radius: float) -> np.ndarray:
    """The 6x6 map [ω, v] → [r ω, v + ω × c] (rotation about ``centre``, in metres at ``radius``)."""
    minus_skew = _minus_skew(centre[None])[0]  # −[c]×: ω × c = −[c]× ω
    return np.block([[radius * np.eye(3), np.zeros((3, 3))], [minus_skew, np.eye(3)]])


def _tangent_from(start: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """[ω, v] with pose = se3_exp([ω, v]) · start (camera frame)."""
    return se3_log(pose @ invert_pose(start))


def align(pose: np.ndarray, K: np.ndarray, photometric: PhotometricTarget | None, gray: np.ndarray | None,
          geometric: GeometricTarget | None, geometric_sigma_m: float,
          blur_levels: tuple[float, ...] = (4.0, 2.0, 0.8), iterations: int = 8,
          anchors_obj: np.ndarray | None = None, anchor_points: float = 5.0,
          blind_anchor: np.ndarray | None = None) -> AlignResult:
    """Refine ``pose`` (ob_in_cam of the current frame) by Levenberg–Marquardt on both residual kinds.

    ``gray`` is the current frame's locally normalised image (``photometric_image``); the target was
    sampled from the keyframe's. Each level blurs both by its σ (coarse to fine, larger basin first).
    A step that raises the robust cost is undone and the damping raised, so the estimate never
    gets worse than its start. ``anchors_obj`` (object-frame points, e.g. the model's bounding-box
    corners) tie the pose weakly to its start — worth ``anchor_points`` geometric correspondences in
    all — so that a direction neither residual constrains (a can's spin with no print in view)
    keeps its initial value instead of following the partial view's boundary. ``blind_anchor`` (from
    :func:`unobservable_anchor`) adds a firm tie along the directions the geometry cannot see.
    """
    pose = np.asarray(pose, np.float64).copy()
    start = pose.copy()
    use_photo = photometric is not None and gray is not None and len(photometric) >= 50
    use_geo = geometric is not None and len(geometric.points_cam) >= 10
    total = 0
    info = np.zeros((6, 6))
    photo_rmse = geo_rmse = float("nan")
    for sigma in (blur_levels if use_photo else (0.0,)):
        if use_photo:
            image = cv2.GaussianBlur(gray, (0, 0), sigma) if sigma > 0 else gray
            grad_x = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3) / 8.0
            grad_y = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=3) / 8.0
            level_intensity = photometric.intensities(sigma)  # the keyframe at the same blur
        scales: dict[str, float] = {}

        def system(p: np.ndarray) -> Linearisation:
            H, g, cost, rp, rg = np.zeros((6, 6)), np.zeros(6), 0.0, float("nan"), float("nan")
            if use_photo:
                r, J = photometric_terms(p, photometric, level_intensity, image, grad_x, grad_y, K)
                if len(r) >= 50:
                    scale = scales.setdefault("p", max(1.4826 * float(np.median(np.abs(r))), 0.05))
                    w = robust_weights(np.abs(r) / scale, "huber", HUBER_K) / scale ** 2
                    # Points that left the image are charged as if at the Huber threshold.
                    missing = len(photometric) - len(r)
                    H += (J * w[:, None]).T @ J
                    g += (J * w[:, None]).T @ r
                    cost += float((w * r ** 2).sum()) + missing * HUBER_K ** 2
                    rp = float(np.sqrt(np.mean(r ** 2)))
            if use_geo:
                r, J = geometric_terms(p, geometric)
                w = robust_weights(np.abs(r) / geometric_sigma_m, "huber", HUBER_K) / geometric_sigma_m ** 2
                H += (J * w[:, None]).T @ J
                g += (J * w[:, None]).T @ r
                cost += float((w * r ** 2).sum())
                rg = float(np.sqrt(np.mean(r ** 2)))
            if anchors_obj is not None and len(anchors_obj):
                r, J = anchor_terms(p, start, anchors_obj)
                w = anchor_points / len(anchors_obj) / geometric_sigma_m ** 2
                H += w * J.T @ J
                g += w * J.T @ r
                cost += w * float(r @ r)
            if blind_anchor is not None:
                r = _tangent_from(start, p)
                H += blind_anchor
                g += blind_anchor @ r
                cost += float(r @ blind_anchor @ r)
            return Linearisation(H, g, cost, (rp, rg))

        result = levenberg_marquardt(
            pose, system, lambda p, delta: se3_exp(delta) @ p, damping=1e-4, min_damping=1e-7,
            max_damping=1e4, max_trials=iterations,
            converged=lambda delta, _before, _after: bool(np.abs(delta[:3]).max() < 1e-5
                                                          and np.abs(delta[3:]).max() < 1e-6))
        pose, total = result.state, total + result.trials
        info = result.linearisation.hessian
        photo_rmse, geo_rmse = result.linearisation.extra
    U, _, Vt = np.linalg.svd(pose[:3, :3])  # re-orthonormalise after the multiplicative updates
    pose[:3, :3] = U @ Vt
    return AlignResult(pose, total, photo_rmse, geo_rmse, info)


def _minus_skew(points: np.ndarray) -> np.ndarray:
    """[N, 3, 3] of −[p]× (the derivative of ω × p with respect to ω)."""
    return -skew(points)
