"""Spin graph: the turn of an axis-symmetric object re-measured over the whole sequence, offline.

About its symmetry axis an axis-symmetric object (a can, a bottle) has no geometry to track, and where its
print is out of view the online tracker can only coast: a wrong rate in the first frames runs on for the
whole turn, and nothing online ties the print's return to the frames that saw it first. Offline every
keyframe is available at once. Each keyframe's print (its grey image divided by the static shading, the
median of the keyframes that differ from it by a pure spin) is unwrapped onto the symmetry axis —
angle θ about the axis × height along it, in gtr's object frame at the keyframe's estimated pose. If that
pose is off by δ about the axis, the keyframe's strip is the print shifted by δ; circular normalised
cross-correlation of two strips measures δ_j − δ_i over the whole circle, so a keyframe where the print
comes back is tied to the keyframes that saw it a turn earlier. A robust 1-D least squares over the
corrections δ (graduated Cauchy kernel; a constant-rate prior where a keyframe is a pure spin from the
previous one, a constant-correction prior elsewhere; δ = 0 at the first keyframe, which defines the
object frame) gives every keyframe's correction T ← T · S(δ), S the rotation by δ about the axis
(object frame). Where the print strips decline, the same graph runs on each keyframe's shape strip: its
depth out of the radius profile (a spray's nozzle and hood), which turns with the object and carries no
shading; where those decline too, on the print strips band-passed in angle (a banded print's one logo
between a facet ripple and smooth camera-fixed shading). Frames between keyframes keep their pose relative
to their keyframe. Degrees, metres; poses are object-in-camera 4x4 (OpenCV camera). The axis itself:
``spin_axis``; the strips: ``spin_strips``; the solve: ``spin_solve``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from gtr.geometry import make_pose
from gtr.tracking.direct import GeometricTarget, blind_rotation_axis
from gtr.tracking.object_model import ObjectModel, frame_cloud
from gtr.pgo.spin_config import SpinGraphConfig, SpinView
from gtr.pgo.spin_axis import MANTLE_XTOL, axis_fit, refine_axis, spin_about
from gtr.pgo.spin_strips import (Strip, StripFrame, remove_static_template, shape_strips, strip_frame,
                                 unwrapped_strips, without_blanks, without_slivers)
from gtr.pgo.spin_pairs import pair_measurements as _pair_measurements
from gtr.pgo.spin_solve import solve_corrections
from gtr.results import FLAG_LOST, FLAG_LOW_TEXTURE

# One view's mantle points (camera frame) and the axis (direction, point; camera frame) re-fitted to them.
_Mantle = tuple[np.ndarray, tuple[np.ndarray, np.ndarray]] | None


def spin_view(index: int, rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, ob_in_cam: np.ndarray,
              low_texture: bool) -> SpinView:
    """A keyframe from its stored RGB [H, W, 3] uint8."""
    return SpinView(index, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), depth_m, mask.astype(bool), ob_in_cam, low_texture)


@dataclass
class SpinGraphResult:
    corrections_deg: dict[int, float]     # keyframe index -> δ (degrees about the axis, object frame)
    poses: dict[int, np.ndarray]          # keyframe index -> corrected pose (only keyframes that moved)
    axis_obj: tuple[np.ndarray, np.ndarray] | None   # (unit direction, point) in the object frame
    measured: int                         # keyframes with a strip of the kind ``strips`` names
    pairs: int                            # pair measurements kept
    agreement: float = 0.0                # share of all measured pairs within 3° of the solution
    coverage: float = 0.0                 # share of the pure-spin keyframe intervals inside a kept pair
    near_agreement: float = 0.0           # share of the near pairs within 3° of the solution
    declined: str = ""                    # why the spin was not corrected ("" when it ran)
    axes_aligned: int = 0                 # keyframes turned onto their own surface's axis (in ``poses`` even when
                                          # the spin was declined)
    rows_left_out: int = 0                # strip rows (heights) off the surface of revolution the result did not use
    strips: str = "print"                 # what the pairs were measured on: "print", "shape" (the print strips
                                          # declined), "band-passed print" (both declined), or either print
                                          # ", slivers left out" (all three declined; ``min_strip_share``)

    @property
    def max_correction_deg(self) -> float:
        return max((abs(v) for v in self.corrections_deg.values()), default=0.0)


def symmetry_axis(views: list[SpinView], K: np.ndarray, config: SpinGraphConfig,
                  mantles: dict[int, _Mantle] | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """The rotation about which the fused keyframe model (object frame) has no geometry, as (unit direction,
    point), or None when the model constrains every rotation (not axis-symmetric). ``mantles`` (by view
    position) keeps the keyframes' own mantles the surface-of-revolution test measured about that axis.
    The model is fused from every (n // 24)-th keyframe; where it shows no axis, from the first
    ``axis_prefixes`` shares of them: a few degrees of tilt error late in a noisy run smear the whole run's
    model out of symmetry (noisy held-out can s2002: weakest-rotation share 0.24 at the tracked poses, 0.005
    at the truth's, 0.002 over the first third), while each keyframe's own mantle still shows its axis."""
    sampled = views[::max(1, len(views) // 24)]
    clouds = [(frame_cloud(view.depth_m, K, view.mask, config.voxel_m), view.ob_in_cam) for view in sampled]
    axis, model = None, None
    for share in (1.0,) + tuple(config.axis_prefixes):   # a smeared tilt can hide the axis of the whole run
        model = _fused_model(clouds[:max(1, int(round(share * len(clouds))))], config.voxel_m)
        if len(model) < 100:
            return None
        axis = blind_rotation_axis(np.eye(4), GeometricTarget(model.points, model.points, model.normals),
                                   config.axis_ratio)
        if axis is not None:
            break
    if axis is None:
        return None
    side = np.abs(model.normals @ axis[0]) < 0.5   # the mantle: a cap's radius varies at one height
    if side.sum() < 100:
        return None
    axis = refine_axis(model.points[side], axis, config.bin_m)
    if config.min_axis_fit > 0 and surface_of_revolution_fit(views, K, axis, config, mantles) < config.min_axis_fit:
        return None  # not a surface of revolution (a nozzle, a hood, a handle): the strips would be skewed
    return axis


def _fused_model(clouds: list[tuple[o3d.geometry.PointCloud, np.ndarray]], voxel_m: float) -> ObjectModel:
    """Camera-frame clouds (:func:`frame_cloud`) fused at their poses (object-in-camera) into one object-frame
    model; each view's cloud is computed once and shared by the whole run's model and its prefixes'."""
    model = ObjectModel(voxel_m)
    for cloud, ob_in_cam in clouds:
        if len(cloud.points):
            model.add(cloud, ob_in_cam)
    return model


def surface_of_revolution_fit(views: list[SpinView], K: np.ndarray, axis_obj: tuple[np.ndarray, np.ndarray],
                              config: SpinGraphConfig, mantles: dict[int, _Mantle] | None = None) -> float:
    """Median over every (n // ``axis_fit_views``)-th keyframe (12–23 of them at the default; all when fewer)
    of ``axis_fit`` on each keyframe's own mantle (2 mm cloud, camera frame), about the axis carried there
    by its pose and re-fitted to that surface. One view's surface carries no pose error, so neither a badly
    tracked turn (which smears the fused model) nor depth noise changes it: only the shape does (dev cans
    and bottles 1.00, sprays 0.96–0.99, both noise levels, session 24)."""
    fits = []
    mantles = {} if mantles is None else mantles
    for k in range(0, len(views), max(1, len(views) // config.axis_fit_views)):
        mantle = mantles[k] = _own_mantle(views[k], K, axis_obj, config)
        if mantle is not None:
            fits.append(axis_fit(mantle[0], mantle[1], config.bin_m, cell_m=config.axis_fit_cell_m,
                                 sector_deg=config.axis_fit_sector_deg))
    return float(np.median(fits)) if fits else 0.0


def _own_mantle(view: SpinView, K: np.ndarray, axis_obj: tuple[np.ndarray, np.ndarray], config: SpinGraphConfig
                ) -> _Mantle:
    """``view``'s own mantle (its 2 mm cloud's points whose normals lie off the axis, camera frame) and the
    axis (direction, point; camera frame) re-fitted with tilt to it from the one its pose carries; None
    with under 200 mantle points."""
    cloud = frame_cloud(view.depth_m, K, view.mask, 0.002)
    points, normals = np.asarray(cloud.points), np.asarray(cloud.normals)
    rotation, translation = view.ob_in_cam[:3, :3], view.ob_in_cam[:3, 3]
    carried = (rotation @ axis_obj[0], rotation @ axis_obj[1] + translation)
    side = np.abs(normals @ carried[0]) < 0.5 if len(points) else np.zeros(0, bool)
    if side.sum() < 200:
        return None
    # Every point, to a loose step tolerance: every 4th point to 1e-8 took twice as long and put the axis
    # 0.27° (median) from the truth instead of 0.08°, and sometimes 7–55° off (noisy held out, session 28).
    return points[side], refine_axis(points[side], carried, config.bin_m, xtol=MANTLE_XTOL)


def spin_unmeasured(flags: int, config: SpinGraphConfig) -> bool:
    """Whether the tracker had no point answer for a frame's spin (its ``gtr.results`` flags): the frame was
    low-texture (dense matching), or lost when ``config.lost_unmeasured``."""
    seen = FLAG_LOW_TEXTURE | (FLAG_LOST if config.lost_unmeasured else 0)
    return bool(flags & seen)


def declined_by_flags(unmeasured: list[bool], config: SpinGraphConfig) -> str:
    """Why the graph does nothing, from the keyframes' :func:`spin_unmeasured` flags alone ("" when it may
    run): it is off, too few keyframes, or the tracker followed points on most of them (its spin is measured
    already). Callers check this before they read any keyframe's images."""
    if not config.enabled:
        return "off"
    if len(unmeasured) < config.min_measured:
        return f"{len(unmeasured)} keyframes"
    textured = 1.0 - float(np.mean(unmeasured))
    if 1.0 - textured < config.min_low_texture:
        return f"points followed ({textured:.0%} of the keyframes)"
    return ""


def optimise_spin_over(keyframes: list[int], unmeasured: list[bool], view_of: Callable[[int, bool], SpinView],
                       K: np.ndarray, config: SpinGraphConfig) -> SpinGraphResult:
    """:func:`optimise_spin` over the keyframes (frame indices, and per keyframe :func:`spin_unmeasured` of its
    flags), reading each one's view (``view_of(index, unmeasured)``) only where the flags alone do not decline
    the graph."""
    reason = declined_by_flags(unmeasured, config)
    if reason:
        return SpinGraphResult({}, {}, None, 0, 0, declined=reason)
    return optimise_spin([view_of(i, low) for i, low in zip(keyframes, unmeasured)], K, config)


def optimise_spin(views: list[SpinView], K: np.ndarray, config: SpinGraphConfig = SpinGraphConfig()
                  ) -> SpinGraphResult:
    """Corrections about the symmetry axis for every keyframe (see the module docstring); an empty result
    when the object is not axis-symmetric or too few keyframes show a print."""
    reason = declined_by_flags([v.low_texture for v in views], config)
    if reason:
        return SpinGraphResult({}, {}, None, 0, 0, declined=reason)
    mantles: dict[int, _Mantle] = {}
    axis = symmetry_axis(views, K, config, mantles)
    if axis is None:
        return SpinGraphResult({}, {}, None, 0, 0, declined="not a surface of revolution")
    tracked = {v.index: v.ob_in_cam for v in views}
    if config.align_axes:
        views = aligned_to_own_axes(views, K, axis, config, mantles)
    result = _spin_corrections(views, K, axis, config)
    poses = {v.index: result.poses.get(v.index, v.ob_in_cam) for v in views}
    result.axes_aligned = sum(v.ob_in_cam is not tracked[v.index] for v in views)
    result.poses = {i: pose for i, pose in poses.items() if pose is not tracked[i]}
    return result


def aligned_to_own_axes(views: list[SpinView], K: np.ndarray, axis_obj: tuple[np.ndarray, np.ndarray],
                        config: SpinGraphConfig, mantles: dict[int, _Mantle] | None = None) -> list[SpinView]:
    """The views with each pose turned (about its axis point, camera frame, the smallest rotation) so that the
    object-frame axis lies where the view's own mantle puts it (its 2 mm cloud, axis re-fitted with tilt),
    where the two differ by more than ``align_min_deg``. The object-frame axis is the one keyframe 0's
    mantle shows (keyframe 0 defines the object frame). A surface of revolution shows its axis in every
    view to a few tenths of a degree (noisy development can s1000: 0.04–0.55° from the truth on 18
    keyframes), where the tracker's noisy poses had drifted 2–9° off it by the tilt. ``mantles`` (by view
    position): mantles already measured about ``axis_obj`` (:func:`symmetry_axis` fills it), not re-read."""
    direction, point = axis_obj
    known = mantles or {}   # those the surface-of-revolution test measured about the same axis
    own = [known[k] if k in known else _own_mantle(view, K, axis_obj, config) for k, view in enumerate(views)]
    measured = [None if mantle is None else mantle[1][0] for mantle in own]
    if measured[0] is None:
        return views
    target = views[0].ob_in_cam[:3, :3].T @ measured[0]
    target *= np.sign(target @ direction) / np.linalg.norm(target)
    out = []
    for view, seen in zip(views, measured):
        pose = view.ob_in_cam
        carried = pose[:3, :3] @ target
        turn = None if seen is None else _turn_between(carried, seen * np.sign(seen @ carried))
        if turn is None or not config.align_min_deg < np.degrees(np.linalg.norm(turn)) <= config.align_max_deg:
            out.append(view)
            continue
        centre = pose[:3, :3] @ point + pose[:3, 3]
        moved = make_pose(Rotation.from_rotvec(turn).as_matrix(), centre)
        out.append(SpinView(view.index, view.gray, view.depth_m, view.mask,
                            moved @ make_pose(np.eye(3), -centre) @ pose, view.low_texture))
    return out


def _turn_between(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """The rotation vector of the smallest rotation taking unit ``a`` onto unit ``b``; None when parallel."""
    cross = np.cross(a, b)
    sine = np.linalg.norm(cross)
    if sine < 1e-12:
        return None
    return cross / sine * np.arctan2(sine, float(a @ b))


def _spin_corrections(views: list[SpinView], K: np.ndarray, axis: tuple[np.ndarray, np.ndarray],
                      config: SpinGraphConfig) -> SpinGraphResult:
    """The spin part of :func:`optimise_spin` about ``axis`` (object frame), from the views' poses, on the
    first strips whose graph passes its gates: the print strips (:func:`_print_corrections`), the shape
    strips (:func:`_shape_fallback`), the print strips band-passed in angle (``band_pass_pairs``); the
    print's decline where none passes."""
    about, off_axis = _spin_table(views, axis[0])
    frame = strip_frame(views, K, axis, config)   # shared by every kind of strip
    unwrapped: dict = {}                           # print strips unwrapped once, read again by the retry
    result = _print_corrections(views, K, axis, about, off_axis, frame, config, unwrapped=unwrapped)
    if result.declined:
        result = _shape_fallback(views, result, about, off_axis, axis, frame, config)
    if result.declined and config.band_pass_pairs:
        band = _print_corrections(views, K, axis, about, off_axis, frame, config, band_pass=True,
                                  unwrapped=unwrapped)
        if not band.declined:
            band.strips = "band-passed print"
            return band
    # Slivers (a hand in front hides most of the object) read wrong pairs: the print strips, then the
    # band-passed ones, again without them, under the same gates and a stricter coverage (the keyframes left
    # out follow the rate prior: development can s1001 behind the hand, 14 strips left spanning 73 % of the
    # turn, 16.5 -> 19.5°; the seven it helped spanned 82-99 %); then without the blank strips too.
    retries = [(0.0, "slivers left out", config.min_strip_share > 0),
               (config.min_strip_contrast, "slivers and blanks left out", config.min_strip_contrast > 0)]
    for min_contrast, left_out, wanted in retries:
        if not result.declined or not wanted:
            continue
        for band_pass, name in ((False, "print"), (True, "band-passed print"))[:1 + config.band_pass_pairs]:
            retried = _print_corrections(views, K, axis, about, off_axis, frame, config, band_pass=band_pass,
                                         min_share=config.min_strip_share, min_contrast=min_contrast,
                                         unwrapped=unwrapped)
            if not retried.declined and retried.coverage >= config.sliver_retry_coverage:
                retried.strips = f"{name}, {left_out}"
                return retried
    return result


def _print_corrections(views: list[SpinView], K: np.ndarray, axis: tuple[np.ndarray, np.ndarray],
                       about: np.ndarray, off_axis: np.ndarray, frame: StripFrame | None, config: SpinGraphConfig,
                       band_pass: bool = False, min_share: float = 0.0, min_contrast: float = 0.0,
                       unwrapped: dict | None = None) -> SpinGraphResult:
    """The graph on the print strips: on the rows where the object is a surface of revolution
    (``max_row_off_profile``); where that declines and rows were left out, again on every row (what a few
    off-profile rows read is better than nothing: noisy development spray s1003, 102° tracked, needs its
    nozzle rows to find pairs at all). ``band_pass``: the strips band-passed in angle
    (:func:`gtr.pgo.spin_strips.band_passed`); ``min_share``: strips with fewer bins than that share of the
    keyframes' 90th percentile left out (:func:`gtr.pgo.spin_strips.without_slivers`); ``min_contrast``:
    strips whose RMS is under that share of the 90th percentile left out (:func:`without_blanks`); ``unwrapped``: the
    strips already unwrapped, by (revolved rows only, band-passed), filled as they are."""
    unwrapped = {} if unwrapped is None else unwrapped

    def strips_of(revolved_only: bool) -> tuple[list[Strip | None], int]:
        key = (revolved_only, band_pass)
        if key not in unwrapped:
            unwrapped[key] = unwrapped_strips(views, K, axis, off_axis, config, frame, revolved_only=revolved_only,
                                              band_pass=band_pass)
        strips, left_out = unwrapped[key]
        # New objects: the graph may rewrite their values.
        return without_blanks(without_slivers(strips, min_share), min_contrast), left_out

    result = None
    if config.max_row_off_profile < 1:
        strips, left_out = strips_of(True)
        result = _corrections_from(views, strips, about, off_axis, axis, config,
                                   min_pair_contrast=config.min_pair_contrast)
        result.rows_left_out = left_out
    if result is None or (result.declined and result.rows_left_out):
        strips, _ = strips_of(False)
        result = _corrections_from(views, strips, about, off_axis, axis, config,
                                   min_pair_contrast=config.min_pair_contrast)
    return result


def _shape_fallback(views: list[SpinView], declined: SpinGraphResult, about: np.ndarray, off_axis: np.ndarray,
                    axis: tuple[np.ndarray, np.ndarray], frame: StripFrame | None, config: SpinGraphConfig
                    ) -> SpinGraphResult:
    """Where the print strips decline: the same graph on the keyframes' shape strips (:func:`shape_strips`:
    depth off the surface of revolution, a spray's nozzle and hood), under the same gates; ``declined``
    where that declines too or ``shape_pairs`` is off. A plain print gives the correlation nothing but
    shading to read (development spray s1009: 34 % of its near pairs within 3° of the truth, 62 % on every
    row); the nozzle turns with the object and carries no shading."""
    if not config.shape_pairs:
        return declined
    shapes = shape_strips(views, axis, config, frame)
    result = _corrections_from(views, shapes, about, off_axis, axis, config, config.shape_max_view_deg)
    if result.declined:
        return declined
    result.strips = "shape"
    return result


def _corrections_from(views: list[SpinView], strips: list[Strip | None], about: np.ndarray, off_axis: np.ndarray,
                      axis: tuple[np.ndarray, np.ndarray], config: SpinGraphConfig, max_view_deg: float = 180.0,
                      min_pair_contrast: float = 0.0) -> SpinGraphResult:
    """:func:`_spin_corrections` from the keyframes' strips (``_spin_table``'s ``about`` / ``off_axis``); pairs
    only between keyframes the tracker turned at most ``max_view_deg`` apart and not between two strips below
    ``min_pair_contrast`` (:func:`_pair_measurements`)."""
    measured = [i for i, s in enumerate(strips) if s is not None]
    if config.static_template and len(measured) >= config.min_background_views:
        remove_static_template(strips, measured, about, config)
    if len(measured) < config.min_measured:
        return SpinGraphResult({}, {}, axis, len(measured), 0, declined=f"{len(measured)} print strips")
    static = {(i, j): -float(about[i, j]) for a, i in enumerate(measured) for j in measured[a + 1:]}
    pairs = _pair_measurements(strips, measured, static, config, max_view_deg, min_pair_contrast)
    if not pairs:
        return SpinGraphResult({}, {}, axis, len(measured), 0, declined="no pair of strips matched")
    pure = [False] + [_turning(about[k - 1, k], off_axis[k - 1, k], config.pure_spin_deg, config.max_off_axis_share,
                               config.still_off_axis_deg) for k in range(1, len(views))]
    frames = [v.index for v in views]
    turned = None
    if config.rate_of == "turn":
        turned = np.concatenate([[0.0], np.cumsum([about[k - 1, k] for k in range(1, len(views))])])
    found = solve_corrections(pairs, pure, frames, turned, config)
    if found is None:
        return SpinGraphResult({}, {}, axis, len(measured), 0, declined="no near pair of strips matched")
    delta, coverage, near_agree = found.delta, found.coverage, found.near_agreement
    result = (axis, len(measured), len(found.near) + len(found.far), found.agreement, coverage, near_agree)
    if coverage < config.min_coverage:  # a few pairs would set the rate of the whole turn
        return SpinGraphResult({}, {}, *result, declined=f"pairs span {coverage:.0%} of the turn")
    intervals = int(np.count_nonzero(pure[1:]))
    if len(found.near) + len(found.far) < config.min_pairs_per_interval * intervals:
        return SpinGraphResult({}, {}, *result,
                               declined=f"{len(found.near) + len(found.far)} pairs for {intervals} turning intervals")
    # Pairs a few keyframes apart that no one set of corrections explains: the strips' correlation read
    # something other than the print (a repeated mark, camera-fixed shading left in a banded print).
    if near_agree < config.min_near_agreement:
        return SpinGraphResult({}, {}, *result, declined=f"near pairs {near_agree:.0%} consistent")
    corrections = {v.index: float(d) for v, d in zip(views, delta)}
    poses = {v.index: v.ob_in_cam @ spin_about(axis, d) for v, d in zip(views, delta) if abs(d) > 1e-6}
    return SpinGraphResult(corrections, poses, *result)


def _spin_table(views: list[SpinView], direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation from every keyframe i to every keyframe j (object frame, R_i⁻¹ R_j): [n, n] degrees about
    the object axis ``direction`` (signed) and [n, n] degrees off it. Where the off-axis part is under
    ``pure_spin_deg`` the pair differs by a pure spin: the camera sees the same surface geometry at every
    pixel."""
    n = len(views)
    relative = np.stack([a.ob_in_cam[:3, :3].T @ b.ob_in_cam[:3, :3] for a in views for b in views])
    rotvec = Rotation.from_matrix(relative).as_rotvec()
    about = rotvec @ direction
    off_axis = np.linalg.norm(rotvec - about[:, None] * direction, axis=1)
    return np.degrees(about).reshape(n, n), np.degrees(off_axis).reshape(n, n)


def _turning(about_deg: float, off_axis_deg: float, tol_deg: float, max_share: float, still_deg: float = 0.0
             ) -> bool:
    """A step between keyframes (its rotation about the axis and off it, :func:`_spin_table`) that is a pure
    spin (off-axis part under ``tol_deg``) whose off-axis part is also at most ``max_share`` of the turn:
    where a turntable stops and the tilt begins, the first tilt steps are small enough to pass ``tol_deg``
    but are not a turn. A step off the axis by at most ``still_deg`` may be a spin the tracker did not see
    (a plain can turning under a tracker that reads it still) and counts as one whatever its turn."""
    if off_axis_deg <= still_deg:
        return True
    return off_axis_deg <= tol_deg and off_axis_deg <= max_share * abs(about_deg)
