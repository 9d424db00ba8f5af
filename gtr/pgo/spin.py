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
(object frame). Frames between keyframes keep their pose relative to their keyframe. Degrees, metres;
poses are object-in-camera 4x4 (OpenCV camera). The axis itself: ``spin_axis``; the solve: ``spin_solve``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from gtr.geometry import invert_pose, make_pose, project, transform_points
from gtr.tracking.direct import GeometricTarget, blind_rotation_axis
from gtr.tracking.object_model import ObjectModel, frame_cloud
from gtr.tracking.print_image import mask_box, static_background
from gtr.pgo.spin_axis import axis_fit, perpendicular_basis, radius_residual, refine_axis, spin_about, wrap_deg
from gtr.pgo.spin_solve import solve_corrections
from gtr.results import FLAG_LOST, FLAG_LOW_TEXTURE

_MANTLE_XTOL = 1e-3   # refine_axis's step tolerance on one view's surface (see its docstring)
# One view's mantle points (camera frame) and the axis (direction, point; camera frame) re-fitted to them.
_Mantle = tuple[np.ndarray, tuple[np.ndarray, np.ndarray]] | None


@dataclass(frozen=True)
class SpinGraphConfig:
    """Settings of the offline spin graph (``spin=`` config group)."""

    enabled: bool = True              # the default since session 20 (spin=off turns it off)
    min_low_texture: float = 0.5      # only where this share of keyframes had no point answer for the spin:
    lost_unmeasured: bool = True      # low texture, or (this on) lost — sensor noise makes SIFT find "texture" on a
                                      # sparse print where no point is then followed (session 23)
    min_axis_fit: float = 0.95        # median over keyframes of the share of their own mantle within 1.5 mm of
                                      # the radius profile, in cells (0 = no check): a surface of revolution
    axis_fit_views: int = 12          # at least this many keyframes it is measured on (every n // this-th)
    axis_fit_cell_m: float = 0.008    # cells: this along the axis ...
    axis_fit_sector_deg: float = 20.0  # ... by this around it; a cell's median residual counts
    axis_ratio: float = 0.03          # the fused model is axis-symmetric: its weakest rotation below this share
    voxel_m: float = 0.004            # fused model for the axis
    bin_deg: float = 1.0              # unwrapped strip: angle bins ...
    bin_m: float = 0.002              # ... and height bins
    min_facing: float = 0.35          # pixels whose surface faces the camera at least this much (cos)
    erode_px: int = 3                 # away from the silhouette
    recentre: bool = True             # each keyframe's axis offset fitted to its own surface
    max_row_off_profile: float = 0.1  # strip rows (heights) where more than this share of the keyframes' surface
                                      # lies off the radius profile are left out (a nozzle, a hood; 1 = keep all),
                                      # unless the graph then declines: then it runs again on every row
    trim_deg: float = 8.0             # drop the strip's first and last degrees in angle
    max_off_axis_share: float = 0.5   # ... and, for the constant-rate prior, at most this share of the turn
    pure_spin_deg: float = 3.0        # keyframes differing by a rotation about the axis up to this off-axis part
    background_views: int = 24        # static shading: median of up to this many pure-spin partners
    min_background_views: int = 6
    sigma_px: float = 2.0             # local normalisation of the print image
    min_overlap: float = 0.3          # a pair's strips overlap in this share of the smaller one's bins at the peak
    min_ncc: float = 0.35             # the correlation peak ...
    min_margin: float = 0.08          # ... beats every other local maximum more than ``exclusion_deg`` away by this
    exclusion_deg: float = 2.0
    static_template: bool = False     # subtract the strips' median at the same camera angle
    static_exclusion_deg: float = 3.0  # ignore the correlation where camera-fixed appearance lines up
    min_coverage: float = 0.5         # pairs kept (near, or far ones within their gate) span at least this share of
                                      # the pure-spin keyframe intervals
    min_near_agreement: float = 0.96  # ... and this share of them lie within 3° of the solution (self-consistent print)
    min_pairs_per_interval: float = 0.25  # ... and there are at least this many kept pairs per pure-spin keyframe
                                          # interval: a few far pairs let through the gap-widened gate would span
                                          # the turn alone (dev noisy bottle s1003: 4 pairs for 96 intervals, 10 → 65°)
    near_keyframes: int = 6           # pairs up to this many keyframes apart set the corrections ...
    far_gate_deg: float = 5.0         # ... farther pairs must agree within max(this,
    far_gate_per_keyframe: float = 0.3  # this × keyframes apart) + this many degrees per turning keyframe
    far_gate_per_gap_deg: float = 1.5   # interval between them that no near pair spans (there the near chain is
                                        # the constant-rate prior alone: a far pair is the only measurement)
    rate_of: str = "turn"             # the constant-rate prior holds the corrected turn (turn) or the correction
    rate_weight: float = 4.0          # constant-rate prior (per keyframe, against one pair measurement)
    hold_weight: float = 1.0          # constant-correction prior where the keyframe is not a pure spin
    kernel_deg: tuple[float, ...] = (60.0, 30.0, 15.0, 8.0, 4.0, 2.0)   # graduated Cauchy scales
    min_measured: int = 3             # keyframes with a print strip needed to do anything
    align_axes: bool = True           # before the spin: each keyframe turned so that its pose's axis lies on the axis
    align_min_deg: float = 1.0        # its own mantle shows, where the two differ by more than this (session 27)

    def __post_init__(self) -> None:
        if self.rate_of not in ("turn", "correction"):
            raise ValueError(f"spin.rate_of must be turn or correction, got {self.rate_of!r}")
        object.__setattr__(self, "kernel_deg", tuple(float(k) for k in self.kernel_deg))


@dataclass
class SpinView:
    """One keyframe as the spin graph reads it: frame index, grey [H, W] uint8, depth [H, W] metres,
    mask [H, W] bool, estimated object-in-camera pose."""

    index: int
    gray: np.ndarray
    depth_m: np.ndarray
    mask: np.ndarray
    ob_in_cam: np.ndarray
    low_texture: bool = True


def spin_view(index: int, rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, ob_in_cam: np.ndarray,
              low_texture: bool) -> SpinView:
    """A keyframe from its stored RGB [H, W, 3] uint8."""
    return SpinView(index, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), depth_m, mask.astype(bool), ob_in_cam, low_texture)


@dataclass
class SpinGraphResult:
    corrections_deg: dict[int, float]     # keyframe index -> δ (degrees about the axis, object frame)
    poses: dict[int, np.ndarray]          # keyframe index -> corrected pose (only keyframes that moved)
    axis_obj: tuple[np.ndarray, np.ndarray] | None   # (unit direction, point) in the object frame
    measured: int                         # keyframes with a print strip
    pairs: int                            # pair measurements kept
    agreement: float = 0.0                # share of all measured pairs within 3° of the solution
    coverage: float = 0.0                 # share of the pure-spin keyframe intervals inside a kept pair
    near_agreement: float = 0.0           # share of the near pairs within 3° of the solution
    declined: str = ""                    # why the spin was not corrected ("" when it ran)
    axes_aligned: int = 0                 # keyframes turned onto their own surface's axis (in ``poses`` even when
                                          # the spin was declined)
    rows_left_out: int = 0                # strip rows (heights) off the surface of revolution the result did not use

    @property
    def max_correction_deg(self) -> float:
        return max((abs(v) for v in self.corrections_deg.values()), default=0.0)


def symmetry_axis(views: list[SpinView], K: np.ndarray, config: SpinGraphConfig,
                  mantles: dict[int, _Mantle] | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """The rotation about which the fused keyframe model (object frame) has no geometry, as (unit direction,
    point), or None when the model constrains every rotation (not axis-symmetric). ``mantles`` (by view
    position) keeps the keyframes' own mantles the surface-of-revolution test measured about that axis."""
    model = ObjectModel(config.voxel_m)
    step = max(1, len(views) // 24)
    for view in views[::step]:
        cloud = frame_cloud(view.depth_m, K, view.mask, config.voxel_m)
        if len(cloud.points):
            model.add(cloud, view.ob_in_cam)
    if len(model) < 100:
        return None
    target = GeometricTarget(model.points, model.points, model.normals)
    axis = blind_rotation_axis(np.eye(4), target, config.axis_ratio)
    if axis is None:
        return None
    side = np.abs(model.normals @ axis[0]) < 0.5   # the mantle: a cap's radius varies at one height
    if side.sum() < 100:
        return None
    axis = refine_axis(model.points[side], axis, config.bin_m)
    if config.min_axis_fit > 0 and surface_of_revolution_fit(views, K, axis, config, mantles) < config.min_axis_fit:
        return None  # not a surface of revolution (a nozzle, a hood, a handle): the strips would be skewed
    return axis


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
    return points[side], refine_axis(points[side], carried, config.bin_m, xtol=_MANTLE_XTOL)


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
        if turn is None or np.degrees(np.linalg.norm(turn)) <= config.align_min_deg:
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
    """The spin part of :func:`optimise_spin` about ``axis`` (object frame), from the views' poses: on the
    strip rows where the object is a surface of revolution (``max_row_off_profile``); where that declines
    and rows were left out, again on every row (what a few off-profile rows read is better than nothing:
    noisy development spray s1003, 102° tracked, needs its nozzle rows to find pairs at all)."""
    about, off_axis = _spin_table(views, axis[0])
    if config.max_row_off_profile < 1:
        strips, left_out = _strips(views, K, axis, off_axis, config, revolved_only=True)
        result = _corrections_from(views, strips, about, off_axis, axis, config)
        result.rows_left_out = left_out
        if not result.declined or not left_out:
            return result
    strips, _ = _strips(views, K, axis, off_axis, config, revolved_only=False)
    return _corrections_from(views, strips, about, off_axis, axis, config)


def _corrections_from(views: list[SpinView], strips: list[_Strip | None], about: np.ndarray, off_axis: np.ndarray,
                      axis: tuple[np.ndarray, np.ndarray], config: SpinGraphConfig) -> SpinGraphResult:
    """:func:`_spin_corrections` from the keyframes' strips (``_spin_table``'s ``about`` / ``off_axis``)."""
    measured = [i for i, s in enumerate(strips) if s is not None]
    if config.static_template and len(measured) >= config.min_background_views:
        _remove_static_template(strips, measured, about, config)
    if len(measured) < config.min_measured:
        return SpinGraphResult({}, {}, axis, len(measured), 0, declined=f"{len(measured)} print strips")
    static = {(i, j): -float(about[i, j]) for a, i in enumerate(measured) for j in measured[a + 1:]}
    pairs = _pair_measurements(strips, measured, static, config)
    if not pairs:
        return SpinGraphResult({}, {}, axis, len(measured), 0, declined="no pair of strips matched")
    pure = [False] + [_turning(about[k - 1, k], off_axis[k - 1, k], config.pure_spin_deg, config.max_off_axis_share)
                      for k in range(1, len(views))]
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


# ------------------------------------------------------------------------------------------ strips
@dataclass
class _Strip:
    values: np.ndarray   # [n_h, n_theta] float32, zero where empty; each height row has zero mean
    valid: np.ndarray    # [n_h, n_theta] float32 0/1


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


def _turning(about_deg: float, off_axis_deg: float, tol_deg: float, max_share: float) -> bool:
    """A step between keyframes (its rotation about the axis and off it, :func:`_spin_table`) that is a pure
    spin (off-axis part under ``tol_deg``) whose off-axis part is also at most ``max_share`` of the turn:
    where a turntable stops and the tilt begins, the first tilt steps are small enough to pass ``tol_deg``
    but are not a turn."""
    return off_axis_deg <= tol_deg and off_axis_deg <= max_share * abs(about_deg)


def _strips(views: list[SpinView], K: np.ndarray, axis_obj: tuple[np.ndarray, np.ndarray], off_axis: np.ndarray,
             config: SpinGraphConfig, revolved_only: bool = False) -> tuple[list[_Strip | None], int]:
    """Every keyframe's unwrapped print strip (None where it has none) and how many height rows were left
    out as off the surface of revolution (``revolved_only``: :func:`_revolved_rows`; each keyframe's axis
    offset is then re-fitted on those rows alone, as a nozzle pulls it by millimetres)."""
    direction, point = axis_obj
    e1, e2 = perpendicular_basis(direction)
    heights = []
    for view in views:  # the height range of the object along the axis
        cam = _masked_points(view, K, 0)[0]
        if len(cam):
            heights.append(((transform_points(invert_pose(view.ob_in_cam), cam) - point) @ direction))
    if not heights:
        return [None] * len(views), 0
    every = np.concatenate(heights)
    h_lo, h_hi = np.percentile(every, 0.5), np.percentile(every, 99.5)
    n_h = max(1, int(np.ceil((h_hi - h_lo) / config.bin_m)))
    n_t = int(round(360.0 / config.bin_deg))
    seen = [_masked_points(view, K, config.erode_px) for view in views]
    points = [_view_axis_point(view, cam, axis_obj, config) for view, (cam, _) in zip(views, seen)]
    revolved = np.ones(n_h, bool)
    if revolved_only:
        revolved = _revolved_rows(views, seen, points, direction, h_lo, n_h, config)
        if config.recentre and not revolved.all():
            points = [_revolved_axis_point(view, cam, point_k, direction, revolved, h_lo, config)
                      for view, (cam, _), point_k in zip(views, seen, points)]
    strips: list[_Strip | None] = []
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
        row_mean = mean.sum(1, keepdims=True) / np.maximum(valid.sum(1, keepdims=True), 1)
        values = np.where(valid, mean - row_mean, 0.0)  # a band running round the axis says nothing
        strips.append(_Strip(values.astype(np.float32), valid.astype(np.float32)))
    return strips, int(np.count_nonzero(~revolved))


def _revolved_rows(views: list[SpinView], seen: list[tuple[np.ndarray, np.ndarray]], points: list[np.ndarray],
                   direction: np.ndarray, h_lo: float, n_h: int, config: SpinGraphConfig) -> np.ndarray:
    """[n_h] bool: the strip rows (``bin_m`` heights from ``h_lo`` along ``direction``, object frame) where the
    object is a surface of revolution. On every (n // ``axis_fit_views``)-th keyframe its masked points
    (``seen``) about its own axis point (``points``) are counted in cells of ``axis_fit_cell_m`` along the
    axis × ``axis_fit_sector_deg`` around it, as :func:`axis_fit` does; a cell whose median radius
    residual exceeds 1.5 mm is off the profile. A row is kept where at most ``max_row_off_profile`` of its
    cells' points, over those keyframes, are off. A spray's nozzle and hood turn with the object but are
    lit and shadowed as no surface of revolution is: with the truth's poses their rows read the pairs
    1–2° toward "not turning" (noisy development sprays s1002, s1005), the rows below 0.07°."""
    e1, e2 = perpendicular_basis(direction)
    per_cell = max(1, int(round(config.axis_fit_cell_m / config.bin_m)))
    n_sectors = int(np.ceil(360.0 / config.axis_fit_sector_deg))
    off = np.zeros(n_h)
    total = np.zeros(n_h)
    for k in range(0, len(views), max(1, len(views) // config.axis_fit_views)):
        cam = seen[k][0]
        if len(cam) < 50:
            continue
        rel = transform_points(invert_pose(views[k].ob_in_cam), cam) - points[k]
        row = np.floor((rel @ direction - h_lo) / config.bin_m).astype(int)
        inside = (row >= 0) & (row < n_h)
        rel, row = rel[inside], row[inside]
        residual = radius_residual(rel, (direction, np.zeros(3)), config.bin_m)
        sector = (np.degrees(np.arctan2(rel @ e2, rel @ e1)) % 360.0 // config.axis_fit_sector_deg).astype(int)
        cell = (row // per_cell) * n_sectors + sector
        order = np.argsort(cell, kind="stable")
        cells, start, count = np.unique(cell[order], return_index=True, return_counts=True)
        median = np.array([np.median(residual[order][a:a + n]) for a, n in zip(start, count)])
        bad = (count >= 8) & (np.abs(median) > 0.0015)
        full = count >= 8
        cell_row = cells // n_sectors
        for rows_of, weight in ((off, bad), (total, full)):
            np.add.at(rows_of, np.clip(cell_row * per_cell, 0, n_h - 1), count * weight)
    cell_off = off[::per_cell] / np.maximum(total[::per_cell], 1)
    return np.repeat(cell_off <= config.max_row_off_profile, per_cell)[:n_h]


def _revolved_axis_point(view: SpinView, cam: np.ndarray, point: np.ndarray, direction: np.ndarray,
                         revolved: np.ndarray, h_lo: float, config: SpinGraphConfig) -> np.ndarray:
    """:func:`_view_axis_point` re-fitted from ``point`` on ``view``'s masked points (``cam``, camera frame)
    in the ``revolved`` rows alone; ``point`` with under 50 of them."""
    if len(cam) < 50:
        return point
    obj = transform_points(invert_pose(view.ob_in_cam), cam)
    row = np.floor(((obj - point) @ direction - h_lo) / config.bin_m).astype(int)
    inside = (row >= 0) & (row < len(revolved))
    inside[inside] = revolved[row[inside]]
    if inside.sum() < 50:
        return point
    return refine_axis(obj[inside][::7], (direction, point), config.bin_m, tilt=False, xtol=_MANTLE_XTOL)[1]


def _roll_any(grid: np.ndarray, reach: int) -> np.ndarray:
    """Circular dilation along the angle axis (axis 1) by ``reach`` bins."""
    return np.logical_or.reduce([np.roll(grid, shift, axis=1) for shift in range(-reach, reach + 1)])


def _roll_all(grid: np.ndarray, reach: int) -> np.ndarray:
    """Circular erosion along the angle axis (axis 1) by ``reach`` bins."""
    return np.logical_and.reduce([np.roll(grid, shift, axis=1) for shift in range(-reach, reach + 1)])


def _remove_static_template(strips: list[_Strip | None], measured: list[int], about: np.ndarray,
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


def _masked_points(view: SpinView, K: np.ndarray, erode_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points [P, 3] and their pixels [P, 2] (u, v) of the (eroded) mask with depth."""
    mask = view.mask.astype(np.uint8)
    if erode_px:
        mask = cv2.erode(mask, np.ones((3, 3), np.uint8), iterations=erode_px)
    v, u = np.nonzero((mask > 0) & (view.depth_m > 0))
    z = view.depth_m[v, u].astype(np.float64)
    cam = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    return cam, np.stack([u, v], axis=1)


def _view_axis_point(view: SpinView, cam: np.ndarray, axis_obj: tuple[np.ndarray, np.ndarray],
                     config: SpinGraphConfig) -> np.ndarray:
    """A point of the axis where ``view``'s own surface (``cam`` [P, 3]: its masked points, camera frame)
    puts it, in the object frame: the pose's translation error moves the axis off that surface (mm on a
    noisy turn). ``axis_obj``'s point itself with ``recentre`` off or too few points."""
    direction, point = axis_obj
    if not config.recentre or len(cam) < 50:
        return point
    obj = transform_points(invert_pose(view.ob_in_cam), cam)
    return refine_axis(obj[::7], (direction, point), config.bin_m, tilt=False, xtol=_MANTLE_XTOL)[1]


def _print_image(views: list[SpinView], k: int, K: np.ndarray, axis_points: list[np.ndarray],
                 off_axis_deg: np.ndarray, config: SpinGraphConfig) -> np.ndarray | None:
    """Keyframe ``k``'s grey image divided by the median of up to ``background_views`` keyframes that
    differ from it by a pure spin (``off_axis_deg`` [n]: each keyframe's rotation from it, off the axis,
    under ``pure_spin_deg``; spread over the sequence), locally normalised; None with too few. The
    partners are aligned on each view's own axis point (``axis_points``, object frame,
    :func:`_view_axis_point`), not on their poses' translations: a few millimetres of translation error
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


# ------------------------------------------------------------------------------------------ pairs
def _pair_measurements(strips: list[_Strip | None], measured: list[int], static: dict[tuple[int, int], float],
                       config: SpinGraphConfig) -> list[tuple[int, int, float, float]]:
    """(i, j, δ_j − δ_i in degrees, weight) for every pair of strips with a distinct correlation peak.
    ``static[(i, j)]`` is the shift at which appearance fixed to the camera (shading the background did not
    remove, a busy print's median) lines up: the correlation there is ignored (±``static_exclusion_deg``),
    and pairs turned less than twice that apart are not measured."""
    n_t = strips[measured[0]].values.shape[1]
    spectra = {}
    for i in measured:
        s = strips[i]
        spectra[i] = (np.fft.rfft(s.values, axis=1), np.fft.rfft(s.valid, axis=1),
                      np.fft.rfft(s.values ** 2, axis=1))
    shifts_deg = np.arange(n_t) * config.bin_deg
    exclusion = int(round(config.exclusion_deg / config.bin_deg))
    out = []
    for a_pos, i in enumerate(measured):
        fa, ma, qa = spectra[i]
        for j in measured[a_pos + 1:]:
            fb, mb, qb = spectra[j]
            # c(s) = Σ_θ A(θ) B(θ + s), over the height rows.
            corr = np.fft.irfft((np.conj(fa) * fb).sum(0), n=n_t)
            overlap = np.fft.irfft((np.conj(ma) * mb).sum(0), n=n_t)
            energy_a = np.fft.irfft((np.conj(qa) * mb).sum(0), n=n_t)
            energy_b = np.fft.irfft((np.conj(ma) * qb).sum(0), n=n_t)
            ncc = corr / np.sqrt(np.maximum(energy_a * energy_b, 1e-12))
            ncc[overlap < config.min_overlap * min(strips[i].valid.sum(), strips[j].valid.sum())] = -1.0
            if config.static_exclusion_deg > 0:
                if abs(static[(i, j)]) < 2 * config.static_exclusion_deg:
                    continue
                ncc[np.abs(wrap_deg(shifts_deg - static[(i, j)])) <= config.static_exclusion_deg] = -1.0
            best = int(np.argmax(ncc))
            peak = float(ncc[best])
            if peak < config.min_ncc:
                continue
            distance = np.abs((np.arange(n_t) - best + n_t // 2) % n_t - n_t // 2)
            # The best other local maximum (a periodic print's next stripe), not the peak's own shoulder.
            peaks = (ncc > np.roll(ncc, 1)) & (ncc >= np.roll(ncc, -1)) & (distance > exclusion)
            rival = float(ncc[peaks].max(initial=-1.0))
            if peak - rival < config.min_margin:
                continue
            left, right = ncc[(best - 1) % n_t], ncc[(best + 1) % n_t]
            offset = 0.0
            curvature = left - 2 * peak + right
            if curvature < 0 and left > -1 and right > -1:
                offset = 0.5 * (left - right) / curvature
            out.append((i, j, float(wrap_deg(shifts_deg[best] + offset * config.bin_deg)), peak))
    return out
