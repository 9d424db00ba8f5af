"""A symmetry axis in the object frame: the axis that makes a model's radius a function of its height
alone (a surface of revolution), how well it does, and rotations about it. Metres and degrees.
"""

from __future__ import annotations

import numpy as np

from gtr.geometry import make_pose, rotation_about

MANTLE_XTOL = 1e-3   # refine_axis's step tolerance on one view's surface (see its docstring)


def axis_fit(points: np.ndarray, axis: tuple[np.ndarray, np.ndarray], bin_m: float, tol_m: float = 0.0015,
             cell_m: float = 0.008, sector_deg: float = 20.0, min_count: int = 8) -> float:
    """Share of ``points`` (counted in cells of ``cell_m`` along the axis × ``sector_deg`` around it, each
    with at least ``min_count`` points) whose cell's median radius residual — radius minus the per-height
    median radius (``bin_m`` bins) — is within ``tol_m``. Depth noise spreads single points but not a
    cell's median (a noisy can fits like a clean one); a nozzle or a handle is a run of cells off the
    profile."""
    direction, centre = axis
    residual = radius_residual(points, axis, bin_m)
    rel = points - centre
    height = rel @ direction
    row = np.floor((height - height.min()) / cell_m).astype(np.int64)
    _, count, median = cell_medians(rel, direction, residual, row, sector_deg, min_count)
    if not len(count):
        return 0.0
    return float(count[np.abs(median) <= tol_m].sum() / count.sum())


def cell_medians(rel: np.ndarray, direction: np.ndarray, residual: np.ndarray, row: np.ndarray,
                 sector_deg: float, min_count: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The median of ``residual`` per cell — integer ``row`` (a height cell along ``direction``) ×
    ``sector_deg`` around it, ``rel`` [P, 3] the points relative to a point of the axis — over the cells with
    at least ``min_count`` points: (each such cell's row, its point count, its median)."""
    e1, e2 = perpendicular_basis(direction)
    angle = np.degrees(np.arctan2(rel @ e2, rel @ e1)) % 360.0
    n_sectors = int(np.ceil(360.0 / sector_deg))
    cell = row.astype(np.int64) * n_sectors + (angle // sector_deg).astype(np.int64)
    order = np.argsort(cell, kind="stable")
    cells, start, count = np.unique(cell[order], return_index=True, return_counts=True)
    sorted_residual = residual[order]
    full = count >= min_count
    median = np.array([np.median(sorted_residual[a:a + n]) for a, n in zip(start[full], count[full])])
    return cells[full] // n_sectors, count[full], median


def radius_residual(points: np.ndarray, axis: tuple[np.ndarray, np.ndarray], bin_m: float,
                    bins: np.ndarray | None = None) -> np.ndarray:
    """Each point's radius about ``axis`` minus the median radius of its height bin (metres): ``bin_m`` from
    the lowest point, or the given non-negative ``bins`` [P] (ints)."""
    d, c = axis
    rel = points - c
    h = rel @ d
    r = np.linalg.norm(rel - h[:, None] * d, axis=1)
    if bins is None:
        bins = np.floor((h - h.min()) / bin_m).astype(int)
    order = _by_bin_then_value(bins, r)   # per-bin median radius: a nozzle or a handle does not pull it
    starts = np.searchsorted(bins[order], np.arange(bins.max() + 1))
    ends = np.searchsorted(bins[order], np.arange(bins.max() + 1), side="right")
    median = r[order][np.clip((starts + ends - 1) // 2, 0, len(r) - 1)]
    return r - median[bins]


def _by_bin_then_value(bins: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Indices ordering by ``bins`` (non-negative ints), then by ``values`` within a bin: the order of
    ``np.lexsort((values, bins))`` up to ties of equal values (so the same values in the same places), by
    a value sort and a stable radix sort of the 16-bit bins, about four times faster."""
    by_value = np.argsort(values)
    narrow = bins[by_value].astype(np.int16) if bins.max(initial=0) < 2 ** 15 else bins[by_value]
    return by_value[np.argsort(narrow, kind="stable")]


def perpendicular_basis(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors e1, e2 with (e1, e2, direction) right-handed and orthonormal."""
    e1 = np.cross(direction, [1.0, 0.0, 0.0] if abs(direction[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(direction, e1)


def refine_axis(points: np.ndarray, axis: tuple[np.ndarray, np.ndarray], bin_m: float, tilt: bool = True,
                xtol: float = 1e-8) -> tuple[np.ndarray, np.ndarray]:
    """The axis that makes the model's radius a function of the height alone: robust least squares over
    the axis tilt (2) and offset (2), the radius profile re-fitted per height bin at every step. The
    normals' axis is ~1 mm off; a 1 mm offset skews the unwrapped angle by ~2° on a 3 cm radius.
    ``xtol`` is scipy's relative step tolerance: 1e-3 ends the fit of one view's mantle in about a third
    of the steps, within 0.04° and 0.05 mm of the 1e-8 fit (noisy can, bottle, spray, session 28)."""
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
    fit = least_squares(residual, np.zeros(len(scale)), loss="cauchy", f_scale=bin_m / 2, x_scale=scale,
                        xtol=xtol)
    return axis_of(fit.x)


def spin_about(axis_obj: tuple[np.ndarray, np.ndarray], angle_deg: float) -> np.ndarray:
    """The 4x4 rotation by ``angle_deg`` about the object-frame axis (direction, point)."""
    direction, point = axis_obj
    rot = rotation_about(direction, np.radians(angle_deg))
    return make_pose(rot, point - rot @ point)


def wrap_deg(angle_deg: np.ndarray | float) -> np.ndarray | float:
    """Angles wrapped to [-180, 180) degrees."""
    return (np.asarray(angle_deg) + 180.0) % 360.0 - 180.0
