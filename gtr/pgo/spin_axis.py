"""A symmetry axis in the object frame: the axis that makes a model's radius a function of its height
alone (a surface of revolution), how well it does, and rotations about it. Metres and degrees.
"""

from __future__ import annotations

import numpy as np

from gtr.geometry import make_pose, rotation_about


def axis_fit(points: np.ndarray, axis: tuple[np.ndarray, np.ndarray], bin_m: float, tol_m: float = 0.0015,
             noise_sigmas: float = 0.0) -> float:
    """Share of ``points`` within ``tol_m`` of the per-height median radius about ``axis`` — or, when
    ``noise_sigmas`` > 0 and it is wider, within that many robust standard deviations of the residuals
    (1.4826 × their median absolute value): depth noise spreads a true surface of revolution evenly, while a
    nozzle or a handle is a minority far off the profile."""
    residual = np.abs(radius_residual(points, axis, bin_m))
    tolerance = max(tol_m, noise_sigmas * 1.4826 * float(np.median(residual))) if len(residual) else tol_m
    return float(np.mean(residual < tolerance))


def radius_residual(points: np.ndarray, axis: tuple[np.ndarray, np.ndarray], bin_m: float) -> np.ndarray:
    """Each point's radius about ``axis`` minus the median radius of its height bin (metres)."""
    d, c = axis
    rel = points - c
    h = rel @ d
    r = np.linalg.norm(rel - h[:, None] * d, axis=1)
    bins = np.floor((h - h.min()) / bin_m).astype(int)
    order = np.lexsort((r, bins))   # per-bin median radius: a nozzle or a handle does not pull it
    starts = np.searchsorted(bins[order], np.arange(bins.max() + 1))
    ends = np.searchsorted(bins[order], np.arange(bins.max() + 1), side="right")
    median = r[order][np.clip((starts + ends - 1) // 2, 0, len(r) - 1)]
    return r - median[bins]


def perpendicular_basis(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors e1, e2 with (e1, e2, direction) right-handed and orthonormal."""
    e1 = np.cross(direction, [1.0, 0.0, 0.0] if abs(direction[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(direction, e1)


def refine_axis(points: np.ndarray, axis: tuple[np.ndarray, np.ndarray], bin_m: float, tilt: bool = True
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The axis that makes the model's radius a function of the height alone: robust least squares over
    the axis tilt (2) and offset (2), the radius profile re-fitted per height bin at every step. The
    normals' axis is ~1 mm off; a 1 mm offset skews the unwrapped angle by ~2° on a 3 cm radius."""
    from scipy.optimize import least_squares

    direction, point = axis
    e1, e2 = perpendicular_basis(direction)

    def axis_of(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if not tilt:
            return direction, point + x[0] * e1 + x[1] * e2
        d = direction + x[0] * e1 + x[1] * e2
        return d / np.linalg.norm(d), point + x[2] * e1 + x[3] * e2

    def residual(x: np.ndarray) -> np.ndarray:
        return radius_residual(points, axis_of(x), bin_m)

    scale = [0.01, 0.01, 0.001, 0.001] if tilt else [0.001, 0.001]
    fit = least_squares(residual, np.zeros(len(scale)), loss="cauchy", f_scale=bin_m / 2, x_scale=scale)
    return axis_of(fit.x)


def spin_about(axis_obj: tuple[np.ndarray, np.ndarray], angle_deg: float) -> np.ndarray:
    """The 4x4 rotation by ``angle_deg`` about the object-frame axis (direction, point)."""
    direction, point = axis_obj
    rot = rotation_about(direction, np.radians(angle_deg))
    return make_pose(rot, point - rot @ point)


def wrap_deg(angle_deg: np.ndarray | float) -> np.ndarray | float:
    """Angles wrapped to [-180, 180) degrees."""
    return (np.asarray(angle_deg) + 180.0) % 360.0 - 180.0
