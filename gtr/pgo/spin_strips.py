"""Print strips of the spin graph: each keyframe's print unwrapped onto the symmetry axis.

A keyframe's grey image divided by its static shading (the median of the keyframes that differ from it by a
pure spin, aligned on each one's own axis point) is unwrapped onto the axis — angle θ about it × height
along it, in the object frame at the keyframe's estimated pose — on the heights where the object is a
surface of revolution. Degrees, metres; poses object-in-camera 4x4 (OpenCV camera). What uses the strips:
``gtr.pgo.spin``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d

from gtr.geometry import invert_pose, project, transform_points
from gtr.pgo.spin_axis import MANTLE_XTOL, cell_medians, perpendicular_basis, radius_residual, refine_axis
from gtr.pgo.spin_config import SpinGraphConfig, SpinView
from gtr.tracking.print_image import mask_box, static_background

@dataclass
class Strip:
    """One keyframe's print unwrapped onto the axis: height rows × angle bins (``bin_m`` × ``bin_deg``)."""

    values: np.ndarray   # [n_h, n_theta] float32, zero where empty; each height row has zero mean
    valid: np.ndarray    # [n_h, n_theta] float32 0/1


@dataclass
class StripFrame:
    """What every strip of one axis shares: the height range (rows of ``bin_m`` from ``h_lo``, object frame),
    each keyframe's masked points and pixels (:func:`masked_points`, eroded) and its own axis point
    (:func:`view_axis_point`)."""

    h_lo: float
    n_h: int
    seen: list[tuple[np.ndarray, np.ndarray]]
    points: list[np.ndarray]


def strip_frame(views: list[SpinView], K: np.ndarray, axis_obj: tuple[np.ndarray, np.ndarray],
                config: SpinGraphConfig) -> StripFrame | None:
    """The :class:`StripFrame` of ``axis_obj`` (object frame); None when no keyframe has a masked point."""
    direction, point = axis_obj
    heights = []
    for view in views:  # the height range of the object along the axis
        cam = masked_points(view, K, 0)[0]
        if len(cam):
            heights.append(((transform_points(invert_pose(view.ob_in_cam), cam) - point) @ direction))
    if not heights:
        return None
    every = np.concatenate(heights)
    h_lo, h_hi = np.percentile(every, 0.5), np.percentile(every, 99.5)
    n_h = max(1, int(np.ceil((h_hi - h_lo) / config.bin_m)))
    seen = [masked_points(view, K, config.erode_px) for view in views]
    points = [view_axis_point(view, cam, axis_obj, config) for view, (cam, _) in zip(views, seen)]
    return StripFrame(float(h_lo), n_h, seen, points)


def unwrapped_strips(views: list[SpinView], K: np.ndarray, axis_obj: tuple[np.ndarray, np.ndarray],
                     off_axis: np.ndarray, config: SpinGraphConfig, frame: StripFrame | None,
                     revolved_only: bool = False, band_pass: bool = False) -> tuple[list[Strip | None], int]:
    """Every keyframe's unwrapped print strip (None where it has none) in ``frame`` (:func:`strip_frame`)
    and how many height rows were left out as off the surface of revolution (``revolved_only``:
    :func:`_revolved_rows`; each keyframe's axis offset is then re-fitted on those rows alone, as a nozzle
    pulls it by millimetres). ``band_pass``: each strip row band-passed in angle (:func:`band_passed`)."""
    if frame is None:
        return [None] * len(views), 0
    direction = axis_obj[0]
    e1, e2 = perpendicular_basis(direction)
    h_lo, n_h, seen, points = frame.h_lo, frame.n_h, frame.seen, frame.points
    n_t = int(round(360.0 / config.bin_deg))
    revolved = np.ones(n_h, bool)
    if revolved_only:
        revolved = _revolved_rows(views, seen, points, direction, h_lo, n_h, config)
        if config.recentre and not revolved.all():
            points = [_revolved_axis_point(view, cam, point_k, direction, revolved, h_lo, config)
                      for view, (cam, _), point_k in zip(views, seen, points)]
    strips: list[Strip | None] = []
    for k, view in enumerate(views):
        printed = _print_image(views, k, K, points, off_axis[k], config)
        if printed is None:
            strips.append(None)
            continue
        cam, pixels = seen[k]
        if len(cam) < 50:
            strips.append(None)
            continue
        obj = transform_points(invert_pose(view.ob_in_cam), cam)
        rel = obj - points[k]
        h = rel @ direction
        radial = rel - h[:, None] * direction
        theta = np.degrees(np.arctan2(radial @ e2, radial @ e1)) % 360.0
        normal_cam = radial @ view.ob_in_cam[:3, :3].T
        normal_cam /= np.linalg.norm(normal_cam, axis=1, keepdims=True) + 1e-12
        facing = -(normal_cam * cam).sum(1) / (np.linalg.norm(cam, axis=1) + 1e-12)
        row = np.floor((h - h_lo) / config.bin_m).astype(int)
        col = np.floor(theta / config.bin_deg).astype(int) % n_t
        keep = (facing >= config.min_facing) & (row >= 0) & (row < n_h)
        keep[keep] = revolved[row[keep]]
        flat = row[keep] * n_t + col[keep]
        value = printed[pixels[keep, 1], pixels[keep, 0]].astype(np.float64)
        total = np.bincount(flat, weights=value, minlength=n_h * n_t).reshape(n_h, n_t)
        count = np.bincount(flat, minlength=n_h * n_t).reshape(n_h, n_t)
        valid = count > 0
        if config.trim_deg > 0:  # the window's edges in angle: the silhouette and the terminator stay there
            reach = int(round(config.trim_deg / config.bin_deg))
            filled = _roll_all(_roll_any(valid, 3), 3)          # the window without its sampling holes
            valid &= _roll_all(filled, reach)
        mean = np.where(valid, total / np.maximum(count, 1), 0.0)
        if band_pass:
            mean = band_passed(mean, valid, config.band_pass_deg, config.bin_deg)
        row_mean = mean.sum(1, keepdims=True) / np.maximum(valid.sum(1, keepdims=True), 1)
        values = np.where(valid, mean - row_mean, 0.0)  # a band running round the axis says nothing
        strips.append(Strip(values.astype(np.float32), valid.astype(np.float32)))
    return strips, int(np.count_nonzero(~revolved))


def without_blanks(strips: list[Strip | None], min_share: float) -> list[Strip | None]:
    """``strips`` as new Strip objects (their arrays shared), None for every strip whose RMS value is under
    ``min_share`` of the strips' 90th percentile (0: none left out). A keyframe that sees none of a banded
    print's marks holds only residual shading fixed to the camera once its rows' means are removed, and its
    pairs read a shift just outside the camera-fixed one (development banded bottle s1013 at its true poses:
    25 of 56 near pairs off by 3-27°, 24 of them with a strip of RMS 0.059-0.083, where 27 of the 31 right
    ones have both at 0.083-0.118; 2 of 29 off without them)."""
    return _without_below(strips, [strip_rms(s) if s is not None else 0.0 for s in strips], min_share, 0.0)


def strip_rms(strip: Strip) -> float:
    """The RMS of a strip's values over its valid bins (log-ratio units)."""
    return float(np.sqrt((strip.values ** 2).sum() / max(float(strip.valid.sum()), 1.0)))


def without_slivers(strips: list[Strip | None], min_share: float) -> list[Strip | None]:
    """``strips`` as new Strip objects (their arrays shared), None for every strip with fewer valid bins than
    ``min_share`` of the strips' 90th percentile (0: none left out). Where a hand hides most of a can
    (development can s1000) such strips hold 1–17 % of the bins against 21–25 %, and at the true poses 95 %
    of the near pairs were consistent, 100 % without them."""
    sizes = [float(strip.valid.sum()) if strip is not None else 0.0 for strip in strips]
    return _without_below(strips, sizes, min_share, 1.0)


def _without_below(strips: list[Strip | None], measure: list[float], min_share: float, least: float
                   ) -> list[Strip | None]:
    """``strips`` as new Strip objects, None where ``measure`` (one value per strip) is under ``min_share`` of
    the 90th percentile over the strips that exist, or under ``least`` (nothing left out at ``min_share`` 0)."""
    known = [m for m, strip in zip(measure, strips) if strip is not None]
    floor = max(min_share * float(np.percentile(known, 90)), least) if known and min_share > 0 else 0.0
    return [None if strip is None or m < floor else Strip(strip.values, strip.valid)
            for strip, m in zip(strips, measure)]


def band_passed(values: np.ndarray, valid: np.ndarray, sigmas_deg: tuple[float, float], bin_deg: float
                ) -> np.ndarray:
    """``values`` [n_h, n_theta] blurred in angle by a Gaussian of ``sigmas_deg[0]`` minus their blur by
    ``sigmas_deg[1]``, both as normalised convolutions over ``valid`` (the view's window): what lies between
    the two scales. On a banded print with one logo (development bottle s1008) the strips are otherwise
    ruled by two things that carry no spin: a ripple at the mesh's 2.8° facet period, whose neighbouring
    correlation peaks defeat the margin test, and a smooth camera-fixed shading residual, whose broad
    correlation hump pulled the pairs across the stretch without the logo to a third of their true shift."""
    def blur(a: np.ndarray, sigma_deg: float) -> np.ndarray:
        return gaussian_filter1d(a, sigma_deg / bin_deg, axis=1, mode="wrap", truncate=3.0)

    weight = valid.astype(np.float64)
    masked = np.where(valid, values, 0.0)
    fine, coarse = (blur(masked, s) / np.maximum(blur(weight, s), 1e-6) for s in sigmas_deg)
    return np.where(valid, fine - coarse, 0.0)


def shape_strips(views: list[SpinView], axis_obj: tuple[np.ndarray, np.ndarray], config: SpinGraphConfig,
                 frame: StripFrame | None) -> list[Strip | None]:
    """Every keyframe's shape strip in ``frame``: where its masked points stand out of the radius profile (a
    spray's nozzle and hood), as occupancy. Heights: those whose cells lie more than ``shape_row_off_m``
    off the profile in over ``max_row_off_profile`` of the points (:func:`_revolved_rows`), and one cell
    around. A point counts where its radius about the view's own axis point exceeds the median radius of
    its 2 mm row by more than ``shape_min_residual_m``; rows of the strip are height × how far out (``bin_m``
    steps, up to ``shape_clip_m``), columns ``bin_deg`` of angle, blurred by one bin. Occupancy, not the
    mean residual per bin: two views of a protrusion see different faces of it, and a mean reads that as a
    turn toward the camera (a plain spray at its true poses: −0.37° per 7.5° step; occupied bins −0.15°). A
    strip row occupied over more than ``shape_max_band_share`` of the angles the view sees at that height,
    or over ``shape_max_width_deg``, is a band round the axis (a can's rim) and emptied. None where fewer
    than ``shape_min_bins`` bins are occupied (a can, a bottle, a view with its nozzle behind). Depth turns
    with the object and carries no shading: on a plain print it is all that does."""
    if frame is None:
        return [None] * len(views)
    direction = axis_obj[0]
    e1, e2 = perpendicular_basis(direction)
    n_t = int(round(360.0 / config.bin_deg))
    off_rows = ~_revolved_rows(views, frame.seen, frame.points, direction, frame.h_lo, frame.n_h, config,
                               off_m=config.shape_row_off_m)
    reach = max(1, int(round(config.axis_fit_cell_m / config.bin_m)))   # and one cell around (a hood's top)
    off_rows = np.convolve(off_rows.astype(float), np.ones(2 * reach + 1), mode="same") > 0
    if not off_rows.any():
        return [None] * len(views)
    points = frame.points
    if config.recentre:
        points = [_revolved_axis_point(view, cam, point_k, direction, ~off_rows, frame.h_lo, config)
                  for view, (cam, _), point_k in zip(views, frame.seen, frame.points)]
    row_of = np.cumsum(off_rows) - 1            # strip row of each off-profile height row
    n_res = max(1, int(np.ceil((config.shape_clip_m - config.shape_min_residual_m) / config.bin_m)))
    n_off = int(off_rows.sum())
    n_rows = n_off * n_res
    strips: list[Strip | None] = []
    for k, view in enumerate(views):
        cam = frame.seen[k][0]
        if len(cam) < 50:
            strips.append(None)
            continue
        rel = transform_points(invert_pose(view.ob_in_cam), cam) - points[k]
        row = np.floor((rel @ direction - frame.h_lo) / config.bin_m).astype(int)
        inside = (row >= 0) & (row < frame.n_h)
        rel, row = rel[inside], row[inside]
        if len(rel) < 50:
            strips.append(None)
            continue
        residual = radius_residual(rel, (direction, np.zeros(3)), config.bin_m, bins=row)
        col = np.floor(np.degrees(np.arctan2(rel @ e2, rel @ e1)) % 360.0 / config.bin_deg).astype(int) % n_t
        in_rows = off_rows[row] & (residual > -config.shape_min_residual_m)   # the mantle, not a lid inside it
        window = np.bincount(row_of[row[in_rows]] * n_t + col[in_rows], minlength=n_off * n_t)
        window = (window.reshape(n_off, n_t) > 0).sum(1)          # angle bins this view sees per height
        keep = in_rows & (residual > config.shape_min_residual_m)
        row, col, residual = row[keep], col[keep], residual[keep]
        res_bin = np.minimum(((residual - config.shape_min_residual_m) / config.bin_m).astype(int), n_res - 1)
        flat = (row_of[row] * n_res + res_bin) * n_t + col
        occupied = np.bincount(flat, minlength=n_rows * n_t).reshape(n_rows, n_t) > 0
        # A band round the axis (a can's rim, a lid's step) fills its row across the view's window: it
        # turns with the camera's window, not with the object.
        band = occupied.sum(1) > np.minimum(config.shape_max_band_share * np.repeat(window, n_res),
                                            config.shape_max_width_deg / config.bin_deg)
        occupied[band] = False
        if occupied.sum() < config.shape_min_bins:
            strips.append(None)
            continue
        blurred = gaussian_filter1d(occupied.astype(np.float32), 1.0, axis=1, mode="wrap", truncate=3.0)
        strips.append(Strip(blurred, np.ones_like(blurred)))
    return strips


def _revolved_rows(views: list[SpinView], seen: list[tuple[np.ndarray, np.ndarray]], points: list[np.ndarray],
                   direction: np.ndarray, h_lo: float, n_h: int, config: SpinGraphConfig,
                   off_m: float = 0.0015) -> np.ndarray:
    """[n_h] bool: the strip rows (``bin_m`` heights from ``h_lo`` along ``direction``, object frame) where the
    object is a surface of revolution. On every (n // ``axis_fit_views``)-th keyframe its masked points
    (``seen``) about its own axis point (``points``) are counted in cells of ``axis_fit_cell_m`` along the
    axis × ``axis_fit_sector_deg`` around it, as :func:`axis_fit` does; a cell whose median radius
    residual exceeds ``off_m`` (1.5 mm) is off the profile. A row is kept where at most
    ``max_row_off_profile`` of its cells' points, over those keyframes, are off. A spray's nozzle and hood
    turn with the object but are lit and shadowed as no surface of revolution is: with the truth's poses
    their rows read the pairs 1–2° toward "not turning" (noisy development sprays s1002, s1005), the rows
    below 0.07°."""
    per_cell = max(1, int(round(config.axis_fit_cell_m / config.bin_m)))
    n_cells = -(-n_h // per_cell)
    off = np.zeros(n_cells)
    total = np.zeros(n_cells)
    for k in range(0, len(views), max(1, len(views) // config.axis_fit_views)):
        cam = seen[k][0]
        if len(cam) < 50:
            continue
        rel = transform_points(invert_pose(views[k].ob_in_cam), cam) - points[k]
        row = np.floor((rel @ direction - h_lo) / config.bin_m).astype(int)
        inside = (row >= 0) & (row < n_h)
        rel, row = rel[inside], row[inside]
        residual = radius_residual(rel, (direction, np.zeros(3)), config.bin_m)
        cell_row, count, median = cell_medians(rel, direction, residual, row // per_cell,
                                               config.axis_fit_sector_deg)
        off += np.bincount(cell_row, weights=count * (np.abs(median) > off_m), minlength=n_cells)
        total += np.bincount(cell_row, weights=count, minlength=n_cells)
    cell_off = off / np.maximum(total, 1)
    return np.repeat(cell_off <= config.max_row_off_profile, per_cell)[:n_h]


def _revolved_axis_point(view: SpinView, cam: np.ndarray, point: np.ndarray, direction: np.ndarray,
                         revolved: np.ndarray, h_lo: float, config: SpinGraphConfig) -> np.ndarray:
    """:func:`view_axis_point` re-fitted from ``point`` on ``view``'s masked points (``cam``, camera frame)
    in the ``revolved`` rows alone; ``point`` with under 50 of them."""
    if len(cam) < 50:
        return point
    obj = transform_points(invert_pose(view.ob_in_cam), cam)
    row = np.floor(((obj - point) @ direction - h_lo) / config.bin_m).astype(int)
    inside = (row >= 0) & (row < len(revolved))
    inside[inside] = revolved[row[inside]]
    if inside.sum() < 50:
        return point
    return refine_axis(obj[inside][::7], (direction, point), config.bin_m, tilt=False, xtol=MANTLE_XTOL)[1]


def _roll_any(grid: np.ndarray, reach: int) -> np.ndarray:
    """Circular dilation along the angle axis (axis 1) by ``reach`` bins."""
    return np.logical_or.reduce([np.roll(grid, shift, axis=1) for shift in range(-reach, reach + 1)])


def _roll_all(grid: np.ndarray, reach: int) -> np.ndarray:
    """Circular erosion along the angle axis (axis 1) by ``reach`` bins."""
    return np.logical_and.reduce([np.roll(grid, shift, axis=1) for shift in range(-reach, reach + 1)])


def remove_static_template(strips: list[Strip | None], measured: list[int], about: np.ndarray,
                            config: SpinGraphConfig) -> None:
    """Subtract, in place, what the strips share at the same angle *seen from the camera*: appearance
    fixed to the camera (residual shading, highlights, a busy print's median) sits at a fixed camera
    angle, so the per-bin median of the strips turned back by the keyframes' estimated spin is that
    residue, while the print, spread over the turn, averages out. ``about``: :func:`_spin_table`'s turns."""
    turned = [0.0]
    for a, b in zip(measured[:-1], measured[1:]):
        turned.append(turned[-1] + float(about[a, b]))
    shifts = [-int(round(t / config.bin_deg)) for t in turned]   # object angle → camera angle
    values = np.stack([np.roll(strips[k].values, sh, axis=1) for k, sh in zip(measured, shifts)])
    valid = np.stack([np.roll(strips[k].valid, sh, axis=1) for k, sh in zip(measured, shifts)]) > 0
    enough = valid.sum(0) >= config.min_background_views
    template = np.where(enough, np.nanmedian(np.where(valid, values, np.nan), axis=0), 0.0)
    template = np.nan_to_num(template).astype(np.float32)
    for k, sh in zip(measured, shifts):
        strip = strips[k]
        strip.values = np.where(strip.valid > 0, strip.values - np.roll(template, -sh, axis=1), 0.0).astype(np.float32)


def masked_points(view: SpinView, K: np.ndarray, erode_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points [P, 3] and their pixels [P, 2] (u, v) of the (eroded) mask with depth."""
    mask = view.mask.astype(np.uint8)
    if erode_px:
        mask = cv2.erode(mask, np.ones((3, 3), np.uint8), iterations=erode_px)
    v, u = np.nonzero((mask > 0) & (view.depth_m > 0))
    z = view.depth_m[v, u].astype(np.float64)
    cam = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    return cam, np.stack([u, v], axis=1)


def view_axis_point(view: SpinView, cam: np.ndarray, axis_obj: tuple[np.ndarray, np.ndarray],
                     config: SpinGraphConfig) -> np.ndarray:
    """A point of the axis where ``view``'s own surface (``cam`` [P, 3]: its masked points, camera frame)
    puts it, in the object frame: the pose's translation error moves the axis off that surface (mm on a
    noisy turn). ``axis_obj``'s point itself with ``recentre`` off or too few points."""
    direction, point = axis_obj
    if not config.recentre or len(cam) < 50:
        return point
    obj = transform_points(invert_pose(view.ob_in_cam), cam)
    return refine_axis(obj[::7], (direction, point), config.bin_m, tilt=False, xtol=MANTLE_XTOL)[1]


def _print_image(views: list[SpinView], k: int, K: np.ndarray, axis_points: list[np.ndarray],
                 off_axis_deg: np.ndarray, config: SpinGraphConfig) -> np.ndarray | None:
    """Keyframe ``k``'s grey image divided by the median of up to ``background_views`` keyframes that
    differ from it by a pure spin (``off_axis_deg`` [n]: each keyframe's rotation from it, off the axis,
    under ``pure_spin_deg``; spread over the sequence), locally normalised; None with too few. The
    partners are aligned on each view's own axis point (``axis_points``, object frame,
    :func:`view_axis_point`), not on their poses' translations: a few millimetres of translation error
    between them blurred the median and left camera-fixed shading that pulled the near pairs toward no
    motion (noisy development can s1000: a −1.9° median reading on its first 40 keyframes, 0.1° so
    aligned, session 27)."""
    view = views[k]
    partners = [j for j in range(len(views)) if j != k and off_axis_deg[j] <= config.pure_spin_deg]
    if len(partners) < config.min_background_views:
        return None
    if len(partners) > config.background_views:
        partners = [partners[i] for i in np.linspace(0, len(partners) - 1, config.background_views).round().astype(int)]
    box = mask_box(view.mask)
    if box is None:
        return None

    def centre(j: int) -> np.ndarray:
        return project(transform_points(views[j].ob_in_cam, axis_points[j][None]), K)[0]

    shifts = [centre(k) - centre(j) for j in partners]
    background = static_background([views[j].gray for j in partners] + [view.gray], shifts + [np.zeros(2)], box)
    x0, y0, x1, y1 = box
    contrast = np.zeros(view.gray.shape, np.float32)
    contrast[y0:y1, x0:x1] = np.log((view.gray[y0:y1, x0:x1].astype(np.float32) + 4.0) / (background + 4.0))
    return contrast
