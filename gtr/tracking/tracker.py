"""The online tracker: per frame, hybrid appearance/geometry tracking against the last keyframe.

Per frame (README "How the tracker works"): appearance complexity (SIFT density in the mask) → correspondences to the
last keyframe from the query-point tracker (rich texture) or the dense matcher (low texture) → 3D–3D
correspondences from depth → TEASER++-style robust relative pose → keyframe test (rotation from the
last keyframe, visibility, low texture) → keyframes refined by point-to-plane ICP on the fused
keyframe model. Tracking failures re-localise on the keyframe pool; if that fails too the pose is the
motion prediction refined by ICP, flagged LOST. Poses are always finite and rigid.

Query points are tracked frame to frame (small appearance change per step) from their keyframe
positions; the pose is always solved against the keyframe (no pose chaining between keyframes).
Static-looking tracks are the trap of axis-symmetric objects (rotation-invariant stripes, rims and
caps do not move in the image while the object turns): a cluster of moving tracks that agrees on one
rigid motion cannot come from invariant texture, while a static cluster can, so when both exist the
moving cluster wins ("prefer motion").

The tracker's state after a keyframe is a pure function of the keyframes and the last few poses, so
``restore`` plus a replay of the frames since the last keyframe rebuilds it exactly.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from gtr.geometry import canonical_first_pose, geodesic_deg, invert_pose, is_rigid, project, transform_points
from gtr.results import (FLAG_ABSENT, FLAG_COAST_STOPPED, FLAG_DENSE, FLAG_GEOMETRY_OVERRULED, FLAG_GS_REFINED, FLAG_GS_REJECTED, FLAG_ICP_REJECTED, FLAG_LOST, FLAG_LOW_TEXTURE,
                         FLAG_MASK_PROPAGATED, FLAG_OCCLUDED, FLAG_RELOCALISED, FLAG_SILHOUETTE_OVERRULED,
                         FLAG_SPIN_BLIND, FrameResult)
from gtr.tracking.features import (Keypoints, SiftDetector, appearance_complexity, corner_points, high_pass,
                                   informative_points,
                                   local_normalise, motion_information, structure_tensors, to_gray)
from gtr.tracking.direct import (GeometricTarget, PhotometricTarget, align, blind_rotation_axis, drop_static_samples,
                                 photometric_image, sample_target, spin_scan, unobservable_anchor)
from gtr.tracking.geometry3d import (ObjectModel, associate, frame_cloud, geometric_complexity, geometric_fit,
                                     icp_to_model, lift, view_cosines)
from gtr.tracking.occlusion import PropagationConfig, dilate_mask, find_support_plane, propagate_masks
from gtr.tracking.matching import DenseMatcher, match_descriptors, track_points
from gtr.tracking.print_image import mask_box, print_image, static_background
from gtr.tracking.registration import register
from gtr.tracking.shadows import lighting_changes
from gtr.tracking.silhouette import allowed_region, outside_share
from gtr.splat.keyframes import KeyframeSplats, SplatRefineConfig
from gtr.pgo.graph import EdgeMatches, optimise_pose_graph
from gtr.pgo.loop import LoopDetector, PGOConfig
from gtr.pgo.spin import SpinGraphConfig

MODES = ("auto", "points", "dense")


@dataclass
class TrackerConfig:
    """Every threshold of the online tracker (metres, pixels, degrees)."""

    mode: str = "auto"                      # auto | points | dense
    low_texture_threshold: float = 2.5      # SIFT keypoints per 1000 masked px below which texture is "low"
    max_query_points: int = 400
    keyframe_rotation_deg: float = 10.0     # θ_kf
    min_visibility: float = 0.5             # v_min: surviving / queried points
    noise_bound_m: float = 0.004            # TEASER inlier bound
    min_inliers: int = 8
    max_jump_deg: float = 25.0              # plausibility of a frame-to-frame motion
    max_jump_m: float = 0.05
    high_pass_sigma_px: float = 3.0         # the dense matcher runs on high-passed images
    normalise_sigma_px: float = 2.0         # tracking runs on locally normalised images (shading-robust)
    lk_window_px: int = 11                  # small: large windows straddle curved surfaces and lag
    fb_threshold_px: float = 1.0
    min_silhouette_px: float = 6.0
    min_eigen_ratio: float = 0.15
    min_motion_information: float = 0.1     # drop tracks whose texture cannot see their predicted motion
    dense_min_motion_information: float = 0.1  # ... and dense matches likewise, while the geometry sees every
                                               #     rotation (a spin it cannot see needs them all; 0 = off)
    min_view_cosine: float = 0.5            # drop tracks on surfaces seen more than 60° off-axis
    dense_step_px: int = 6
    voxel_m: float = 0.003
    icp_distances_m: tuple[float, ...] = (0.01, 0.004)
    icp_min_fitness: float = 0.3
    icp_max_correction_deg: float = 8.0
    icp_max_correction_m: float = 0.02
    photometric_points: int = 1500          # keyframe pixels in the joint photometric + geometric refinement
    photometric_blur_px: tuple[float, ...] = (3.0, 1.0)
    refine_iterations: int = 5              # Levenberg–Marquardt steps per image level
    image_term_low_texture: bool = False    # keep the photometric term on low-texture frames
    static_appearance_tol: float = 0.6      # drop keyframe samples the frame repeats at the same pixel (0 = off)
    spin_scan_deg: float = 8.0              # low texture + a blind rotation: 1-D photometric search ± this (0 = off)
    spin_scan_step_deg: float = 0.5
    spin_scan_min_gain: float = 0.1         # ... kept when it lowers the cost by this share of the start's
    spin_scan_min_distinct: float = 0.3     # ... and lies this share below the scan's median cost
    spin_scan_min_samples: int = 30         # ... changed samples it needs
    spin_print_frames: int = 8              # ... compares print images: each divided by the median of this many
                                            #     recent keyframes (static shading removed); 0 = plain images
    spin_print_static_tol: float = 0.3      # ... print images: drop samples the frame repeats at the same pixel
    spin_print_min_gain: float = 0.05       # ... print images: the scan's answer lowers the cost by this share
    spin_scan_gap_deg: float = 16.0         # ... print images: against the latest keyframe turned this far
    spin_scan_lookback: int = 20            # ... among this many recent keyframes (else the last one)
    verify_geometry: bool = True            # lost / re-localised poses must fit the model as well as ICP does
    verify_fitness_margin: float = 0.05     # ... ICP from the prediction wins by this much more fitness
    verify_rmse_ratio: float = 0.8          # ... or, at equal fitness, by this ratio of inlier RMSE
    silhouette_margin: float = 0.02         # given masks: a pose whose model leaves the mask (share of points) by
                                            # this much more than ICP from the prediction does is replaced (0 = off)
    silhouette_tolerance_px: int = 3        # ... mask (and occluder) grown by this much first
    geometric_sigma_m: float = 0.001        # point-to-plane noise of the refinement
    anchor_points_lost: float = 1000.0
    anchor_points: float = 5.0              # weak tie of the refinement to its start (unobservable directions)
    complexity_radius_m: float = 0.01
    relocalise_candidates: int = 4
    min_keyframe_pixels: int = 200          # a frame with less masked depth never becomes a keyframe
    min_object_pixels: int = 100            # a frame with less masked depth is absent (object out of view) ...
    min_propagated_share: float = 0.25      # ... and so is a propagated mask under this share of the last keyframe's
    occluder_track_clearance_px: int = 8    # with an occluder in view: matches this close to it are dropped
                                            # (their tracks end), and a registration ...
    surprise_deg: float = 8.0               # ... this far from the predicted motion ...
    surprise_min_inliers: int = 16          # ... needs this many inliers, else the frame has no answer
    first_mask_only: bool = False           # ignore given masks after frame 0 (propagate them all)
    shadow_ratio: float = 0.75              # dense matches on pixels whose light changed since the keyframe by
                                            # more than this ratio, colour kept (a moving shadow), are dropped
                                            # while the geometry sees every rotation (0 = off)
    shadow_chroma_tol: float = 0.03         # ... chromaticity change below this counts as "colour kept"
    shadow_dilate_px: int = 8               # ... and matches this close to them are dropped too
    occluded_share: float = 0.5             # an occluder hides more of the expected silhouette: flag occluded
    max_hidden_share: float = 1.0           # ... more than this: no keyframe (1 = off; 0.5 measured worse on dev)
    propagation: PropagationConfig = field(default_factory=PropagationConfig)  # masks of frames without one
    velocity_window: int = 5                # poses averaged by the constant-velocity prediction
    lost_anchor: str = "unobservable"       # lost frames: hold the prediction in unobservable | all directions
    lost_observable_ratio: float = 0.05     # ... unobservable: eigenvalue below this share of the largest
    lost_observable_ratio_translation: float = 0.01  # ... the bar for translation-like directions (a can's axial slide)
    coast_window: int = 25                  # ... unobservable: poses whose mean motion lost frames coast on
    coast_break_deg: float = 1.5            # ... a geometric correction above this outside the blind direction
                                            #     (the motion changed) stops the blind coasting (0 = never)
    relocalise_max_deviation_deg: float = 15.0
    refine_all_frames: bool = True          # ICP on every frame (the paper refines keyframes only)
    static_track_px: float = 1.0            # a track that moved less than this since its keyframe is "static"
    min_motion_deg: float = 0.5             # a moving cluster must imply at least this rotation ...
    min_motion_m: float = 0.002             # ... or this translation relative to the keyframe
    min_contradiction_deg: float = 1.5      # predicted turn above which "much less turn" is distrusted
    splat: SplatRefineConfig = field(default_factory=SplatRefineConfig)  # 3DGS render-and-compare (refine=)
    pgo: PGOConfig = field(default_factory=PGOConfig)                    # loop closure + pose graph (pgo=)
    spin: SpinGraphConfig = field(default_factory=SpinGraphConfig)       # offline spin graph (spin=)

    def __post_init__(self) -> None:
        if isinstance(self.pgo, dict):
            self.pgo = PGOConfig(**self.pgo)
        if isinstance(self.spin, dict):
            self.spin = SpinGraphConfig(**self.spin)
        if isinstance(self.splat, dict):
            self.splat = SplatRefineConfig(**self.splat)
        if isinstance(self.propagation, dict):
            self.propagation = PropagationConfig(**self.propagation)
        if self.mode not in MODES:
            raise ValueError(f"tracker mode must be one of {MODES}, got {self.mode!r}")
        if self.lost_anchor not in ("all", "unobservable"):
            raise ValueError(f"tracker lost_anchor must be all or unobservable, got {self.lost_anchor!r}")
        self.icp_distances_m = tuple(float(d) for d in self.icp_distances_m)
        self.photometric_blur_px = tuple(float(b) for b in self.photometric_blur_px)


@dataclass
class Keyframe:
    """A keyframe: its pose, tracking image, depth, mask, query points and their camera-frame 3D."""

    index: int
    ob_in_cam: np.ndarray
    track_image: np.ndarray
    dense_image: np.ndarray
    depth_m: np.ndarray
    mask: np.ndarray
    keypoints: Keypoints          # all SIFT keypoints with valid depth (re-localisation)
    keypoints_xyz: np.ndarray     # [N, 3] camera frame
    query_px: np.ndarray          # [Q, 2] informative query points (SIFT keypoints and corners)
    query_xyz: np.ndarray         # [Q, 3] their camera-frame 3D points
    query_tensors: np.ndarray     # [Q, 3] structure tensors at the query points
    photometric: PhotometricTarget  # strong-gradient pixels for the joint refinement
    low_texture: bool
    geometric_complexity: float
    edge: EdgeMatches | None = None  # tracked matches from the previous keyframe (nodes: keyframe list indices)
    gray: np.ndarray | None = None                # kept for the static background of print images
    spin_target: PhotometricTarget | None = None  # samples of its print image (spin scan)
    rgb: np.ndarray | None = None                 # kept when moving shadows are looked for (shadow_ratio > 0)


@dataclass
class _Frame:
    rgb: np.ndarray
    depth_m: np.ndarray
    mask: np.ndarray
    gray: np.ndarray
    track_image: np.ndarray
    dense_image: np.ndarray
    photo_image: np.ndarray
    keypoints: Keypoints
    complexity: float
    low_texture: bool
    flags: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    cloud: o3d.geometry.PointCloud | None = None  # the masked depth as a cloud, once refinement built it
    confidence: float = float("nan")
    print_image: np.ndarray | None = None  # its print image, when the spin scan made one
    blind_axis: np.ndarray | None = None   # unit camera-frame rotation axis the geometry could not see
    spin_blind: bool | None = None         # the refinement's geometry could not see some rotation (None: not refined)
    matches: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (kf px, kf depth m, frame px) used
    occluder: np.ndarray | None = None     # [H, W] bool: what lies in front of the object


class OnlineTracker:
    """Tracks one object through a sequence; call ``step`` once per frame, in order."""

    def __init__(self, K: np.ndarray, config: TrackerConfig | None = None):
        self.K = np.asarray(K, np.float64)
        self.config = config or TrackerConfig()
        self.sift = SiftDetector()
        self.dense = DenseMatcher(step_px=self.config.dense_step_px, fb_threshold_px=self.config.fb_threshold_px)
        self.keyframes: list[Keyframe] = []
        self.model = ObjectModel(self.config.voxel_m)
        self.splats = KeyframeSplats(self.K, self.config.splat)
        self.history: list[np.ndarray] = []
        self._coasting: tuple[np.ndarray, np.ndarray] | None = None  # velocity kept while lost
        self._coast_broken = False  # the observable motion changed during this lost streak
        self._absent_streak = False                 # the last frames had the object out of view
        self._spin_blind = True  # the last refinement's geometry missed a rotation (until one says otherwise)
        self._last_seen: tuple[np.ndarray, np.ndarray] | None = None  # (depth m, mask) of the last present frame
        self.frames_seen = 0
        # Frame-to-frame chain of the last keyframe's query points.
        self.chain_image: np.ndarray | None = None
        self.chain_px = np.zeros((0, 2), np.float32)
        self.chain_alive = np.zeros(0, bool)
        self.support_plane: np.ndarray | None = None  # the table the object stands on (from frame 0)
        self.loop = LoopDetector(self.config.pgo, self.config.keyframe_rotation_deg)
        self.corrections: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # last PGO: frame -> (old, new) pose
        self._pending_loop: tuple | None = None  # (distance°, keyframe node, frame, tracked px, ok) awaiting closure

    # ----------------------------------------------------------------------------- public
    def step(self, rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray | None, index: int | None = None,
             occluder: np.ndarray | None = None) -> FrameResult:
        """Track one frame: rgb [H, W, 3] uint8, depth [H, W] metres, mask [H, W] bool or None (then it
        is propagated from the model), occluder [H, W] bool or None (a given mask of what is in front of
        the object; added to the occluder found from depth)."""
        start = time.perf_counter()
        index = self.frames_seen if index is None else index
        self.frames_seen = index + 1
        if not self.keyframes:
            if mask is None or not mask.any():
                raise ValueError("the first frame needs a non-empty mask")
            frame = self._prepare(rgb, depth_m, mask, 0)
            frame.occluder = occluder
            pose = canonical_first_pose(depth_m, self.K, mask)
            self.support_plane = find_support_plane(depth_m, self.K, mask)
            kf = self._add_keyframe(index, frame, pose)
            frame.confidence = 1.0  # the object frame is defined by this frame
            self.history.append(pose)
            return self._result(frame, pose, True, kf.geometric_complexity, start)

        predicted = self.predict()
        flags = 0
        given = mask is not None and bool(mask.any()) and not self.config.first_mask_only
        occlusion = propagate_masks(depth_m, self.K, self.model.points, predicted, self.config.voxel_m,
                                    self.config.propagation, self.support_plane, occluder)
        if given:  # the object's own pixels are never occluder (a poor prediction puts them in front)
            occlusion.occluder &= ~mask
        else:
            mask = occlusion.object
            flags |= FLAG_MASK_PROPAGATED
        if self._out_of_view(depth_m, mask, given, occlusion.hidden_px):
            return self._absent(mask, flags, start, occlusion.occluder)
        returning = self._absent_streak
        if returning:
            predicted = self._reacquisition_start(depth_m, mask)
        frame = self._prepare(rgb, depth_m, mask, flags)
        frame.occluder = occlusion.occluder
        last = self.keyframes[-1]
        if returning:  # its rotation is unknown: the keyframes, not the held pose, say where it is
            found = self._reacquire(frame, predicted)
            if found is not None:
                predicted = found
                frame.flags |= FLAG_RELOCALISED
            self.history = [predicted]  # the motion check and the prediction judge from this start
        dense = self._use_dense(frame)
        if dense and self.config.mode == "auto" and self.chain_alive.sum() >= 3 * self.config.min_inliers:
            dense = False  # low texture by the count, but enough live query tracks: they are more precise
        pose, visibility = self._track_against(last, frame, predicted, dense)
        if pose is None and dense and self.config.mode == "auto":  # texture may still be enough for points
            pose, other_visibility = self._track_against(last, frame, predicted, False)
            visibility = max(visibility, other_visibility)
        if pose is None:
            pose = self._relocalise(frame, predicted)
            frame.flags |= FLAG_RELOCALISED if pose is not None else FLAG_LOST
        if pose is None:
            pose = predicted
        is_keyframe = (frame.low_texture or visibility < self.config.min_visibility
                       or geodesic_deg(pose[:3, :3], last.ob_in_cam[:3, :3]) > self.config.keyframe_rotation_deg
                       or bool(frame.flags & (FLAG_LOST | FLAG_RELOCALISED)))
        if is_keyframe and np.count_nonzero(frame.mask & (frame.depth_m > 0)) < self.config.min_keyframe_pixels:
            is_keyframe = False  # nothing to learn from (no depth in the mask): keep the last keyframe
        if occlusion.hidden_share > self.config.occluded_share:
            frame.flags |= FLAG_OCCLUDED
        if occlusion.hidden_share > self.config.max_hidden_share:
            is_keyframe = False  # mostly behind an occluder: the keyframe pool keeps a clearer view
        complexity = float("nan")
        if is_keyframe or self.config.refine_all_frames:
            mark = time.perf_counter()
            pose = self._refine(frame, pose)
            frame.timings["refine"] = (time.perf_counter() - mark) * 1000
            if frame.spin_blind is not None:
                self._spin_blind = frame.spin_blind
        if self.config.verify_geometry and frame.flags & (FLAG_LOST | FLAG_RELOCALISED):
            pose = self._verify_geometry(frame, pose, predicted)
        if self.config.silhouette_margin > 0 and not frame.flags & FLAG_MASK_PROPAGATED:
            pose = self._verify_silhouette(frame, pose, predicted)
        if is_keyframe:
            complexity = self._frame_complexity(frame)
            if self.config.splat.applies(complexity) and len(self.splats):
                mark = time.perf_counter()
                pose = self._refine_splat(frame, pose)
                frame.timings["gs_refine"] = (time.perf_counter() - mark) * 1000
        if not is_rigid(pose, atol=1e-5):  # never write (or keyframe) a non-rigid pose
            pose = self.history[-1].copy()
            frame.flags |= FLAG_LOST
        self.corrections = {}
        frame.confidence = self._confidence(frame, pose)
        if is_keyframe:
            self._add_keyframe(index, frame, pose, complexity)
            if self.config.pgo.enabled:
                mark = time.perf_counter()
                if self._close_loop(frame):
                    pose = self.keyframes[-1].ob_in_cam.copy()
                frame.timings["loop"] = (time.perf_counter() - mark) * 1000
        lost = bool(frame.flags & FLAG_LOST)
        if lost and self._coasting is not None and 0 < self.config.coast_break_deg < \
                _observable_deg(pose @ invert_pose(predicted), frame.blind_axis):
            self._coast_broken = True
        if returning:  # the motion before the absence says nothing about the motion after it
            self.history, self._absent_streak = [], False
        self._last_seen = (depth_m, frame.mask)
        self.history.append(pose)
        if lost and self.config.lost_anchor == "unobservable" and len(self.history) >= 3:
            if self._coast_broken:  # no rotation known: the geometry corrects what it sees, the rest holds
                self._coasting = (np.zeros(3), self._velocity(self.config.velocity_window)[1])
                frame.flags |= FLAG_COAST_STOPPED
            elif self._coasting is None:  # the longer window of tracked frames sets the coasting velocity
                self._coasting = _mean_motion(self.history[:-1][-self.config.coast_window:])
        else:
            self._coasting, self._coast_broken = None, False
        self.history = self.history[-self.history_length:]
        return self._result(frame, pose, is_keyframe, complexity, start)

    def _out_of_view(self, depth_m: np.ndarray, mask: np.ndarray, given: bool, hidden_px: int) -> bool:
        """Too little of the object to track: fewer than ``min_object_pixels`` masked depth pixels, or a
        propagated mask under ``min_propagated_share`` of the last keyframe's (the model projected where
        the object was finds only what lies around it) that the ``hidden_px`` pixels of the expected
        silhouette behind an occluder do not explain (then it is hidden, not gone)."""
        pixels = int(np.count_nonzero(mask & (depth_m > 0)))
        if pixels < self.config.min_object_pixels:
            return True
        last = self.keyframes[-1]
        return not given and pixels + hidden_px < \
            self.config.min_propagated_share * np.count_nonzero(last.mask & (last.depth_m > 0))

    def _absent(self, mask: np.ndarray, flags: int, start: float, occluder: np.ndarray) -> FrameResult:
        """The object is out of view: hold the last pose (flag ``absent``), stop any coasting, and
        re-acquire when it returns (:meth:`_reacquisition_start`, :meth:`_reacquire`)."""
        pose = self.history[-1].copy()
        self._absent_streak = True
        self._coasting, self._coast_broken = None, False
        self.history = (self.history + [pose])[-self.history_length:]
        return FrameResult(ob_in_cam=pose, keyframe=False, flags=flags | FLAG_ABSENT, mask=mask, confidence=0.0,
                           timings_ms={"total": (time.perf_counter() - start) * 1000}, occluder=occluder)

    def _reacquisition_start(self, depth_m: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The start of the first frame after an absence: the held pose moved by the shift of the object
        points' centroid since the object was last seen (its rotation is unknown: kept)."""
        pose = self.history[-1].copy()
        now = _object_centroid(depth_m, mask, self.K)
        before = _object_centroid(*self._last_seen, self.K) if self._last_seen is not None else None
        if now is not None and before is not None:
            pose[:3, 3] += now - before
        return pose

    def predict(self) -> np.ndarray:
        """Constant-velocity prediction of the next pose: the mean per-frame motion over the last
        ``velocity_window`` poses (one noisy pose would otherwise set the velocity). While frames are lost
        with ``lost_anchor = unobservable``, the velocity of the last tracked window is kept: a lost
        frame's pose is the prediction plus geometric corrections, and feeding those back would let
        the directions the geometry cannot see (a can's spin) drift."""
        if len(self.history) < 2:
            return self.history[-1].copy()
        rotvec, displacement = self._coasting if self._coasting is not None else \
            self._velocity(self.config.velocity_window)
        step = np.eye(4)
        step[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
        # The object centre's per-frame displacement, applied about the current centre.
        centre_now = self.history[-1][:3, 3]
        step[:3, 3] = centre_now + displacement - step[:3, :3] @ centre_now
        return step @ self.history[-1]

    def _velocity(self, window: int) -> tuple[np.ndarray, np.ndarray]:
        """(camera-frame rotation vector, object-centre displacement) per frame over the last ``window`` poses."""
        return _mean_motion(self.history[-window:])

    @property
    def history_length(self) -> int:
        """How many recent poses the prediction uses (``restore`` needs at least these)."""
        return max(self.config.velocity_window,
                   self.config.coast_window if self.config.lost_anchor == "unobservable" else 0)

    def restore(self, keyframes: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
                recent_poses: list[np.ndarray], lost_streak: int = 0, coast_stopped: bool = False,
                spin_blind: bool = True) -> None:
        """Rebuild the state right after the last stored keyframe.

        ``keyframes``: ``(index, rgb, depth_m, mask, ob_in_cam)`` of every keyframe, in order;
        ``recent_poses``: the poses of the frames up to and including the last keyframe (the last
        ``history_length`` are kept); ``lost_streak``: how many of the last of them were lost frames (their
        coasting velocity is re-derived from the poses before them, so pass those too); ``coast_stopped``:
        the last of them was flagged ``coast_stopped``; ``spin_blind``: it was flagged ``spin_blind``.
        Then ``step`` the frames after the last keyframe again to reach the exact state of the run.
        """
        # The loop search starts afresh (its state is not stored): see the README's known limits.
        self._reset_keyframe_state()
        for index, rgb, depth_m, mask, pose in keyframes:
            self._add_keyframe(index, self._prepare(rgb, depth_m, mask, 0), np.asarray(pose, np.float64))
        if keyframes:  # the first keyframe is frame 0 with its given mask, as in ``step``
            self.support_plane = find_support_plane(keyframes[0][2], self.K, keyframes[0][3])
        recent = [np.asarray(p, np.float64) for p in recent_poses]
        self.history = recent[-self.history_length:]
        before = recent[:len(recent) - lost_streak]
        if lost_streak and self.config.lost_anchor == "unobservable" and len(before) >= 2:
            self._coasting = _mean_motion(before[-self.config.coast_window:])
            if coast_stopped:
                self._coasting, self._coast_broken = (np.zeros(3), self._velocity(self.config.velocity_window)[1]), True
        self.frames_seen = keyframes[-1][0] + 1 if keyframes else 0
        self._absent_streak = False
        self._spin_blind = spin_blind
        if self.keyframes:
            self._last_seen = (self.keyframes[-1].depth_m, self.keyframes[-1].mask)

    def _reset_keyframe_state(self) -> None:
        """Empty keyframe pool, fused model, 3DGS pool, pose history and loop search."""
        self.keyframes, self.model, self.history = [], ObjectModel(self.config.voxel_m), []
        self._coasting = None
        self.splats = KeyframeSplats(self.K, self.config.splat)
        self.loop = LoopDetector(self.config.pgo, self.config.keyframe_rotation_deg)
        self._pending_loop = None

    # ----------------------------------------------------------------------------- stages
    def _prepare(self, rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, flags: int) -> _Frame:
        mark = time.perf_counter()
        gray = to_gray(rgb)
        keypoints = self.sift.detect(gray, mask)
        complexity = appearance_complexity(keypoints.points, mask)
        low = complexity < self.config.low_texture_threshold
        if low:
            flags |= FLAG_LOW_TEXTURE
        frame = _Frame(rgb, depth_m, mask, gray, local_normalise(gray, self.config.normalise_sigma_px),
                       high_pass(gray, self.config.high_pass_sigma_px),
                       photometric_image(gray, self.config.normalise_sigma_px), keypoints, complexity, low, flags)
        frame.timings["features"] = (time.perf_counter() - mark) * 1000
        return frame

    def _use_dense(self, frame: _Frame) -> bool:
        return self.config.mode == "dense" or (self.config.mode == "auto" and frame.low_texture)

    def _track_against(self, kf: Keyframe, frame: _Frame, predicted: np.ndarray, dense: bool
                       ) -> tuple[np.ndarray | None, float]:
        """Pose of ``frame`` from correspondences to keyframe ``kf`` (None if unreliable), and visibility."""
        cfg = self.config
        mark = time.perf_counter()
        if dense:
            frame.flags |= FLAG_DENSE
            ref_px, cur_px = self.dense.match(kf.dense_image, frame.dense_image, kf.mask)
            src, ok_src = lift(ref_px, kf.depth_m, self.K)
            if cfg.dense_min_motion_information > 0 and len(ref_px) and not self._spin_blind:
                # the aperture problem, as for tracks; a spin the geometry cannot see needs every match
                predicted_px = project(transform_points(predicted @ invert_pose(kf.ob_in_cam), src), self.K)
                ok_src &= motion_information(structure_tensors(kf.track_image, ref_px), predicted_px - ref_px) \
                    >= cfg.dense_min_motion_information
            grid = max(int(np.count_nonzero(kf.mask)) // (cfg.dense_step_px ** 2), 1)
            visibility = min(len(ref_px) / grid, 1.0)
            self._reset_chain(kf)
        else:
            ref_px = kf.query_px
            src = kf.query_xyz
            predicted_px = project(transform_points(predicted @ invert_pose(kf.ob_in_cam), src), self.K)
            alive = self.chain_alive.copy()
            cur_px = self.chain_px.copy()
            if alive.any():
                moved, ok = track_points(self.chain_image, frame.track_image, self.chain_px[alive],
                                         predicted_px[alive], window=cfg.lk_window_px,
                                         fb_threshold_px=cfg.fb_threshold_px)
                cur_px[alive] = moved
                alive[np.flatnonzero(alive)[~ok]] = False
            self.chain_image, self.chain_px, self.chain_alive = frame.track_image, cur_px, alive
            visibility = float(alive.mean()) if len(alive) else 0.0
            # Tracks that cannot see their predicted motion (stripes, rims moving along themselves) get no vote.
            ok_src = alive & (motion_information(kf.query_tensors, predicted_px - ref_px)
                              >= cfg.min_motion_information)
        dst, ok_dst = lift(cur_px, frame.depth_m, self.K)
        h, w = frame.mask.shape
        cu = np.clip(np.round(cur_px[:, 0]).astype(int), 0, w - 1)
        cv_ = np.clip(np.round(cur_px[:, 1]).astype(int), 0, h - 1)
        on_object = frame.mask[cv_, cu]
        occluded = frame.occluder is not None and bool(frame.occluder.any())
        if occluded:  # a window over the occluder follows it; a track it covered follows it when it leaves
            on_object &= ~dilate_mask(frame.occluder, cfg.occluder_track_clearance_px)[cv_, cu]
            if not dense:
                self.chain_alive &= on_object
        good = ok_src & ok_dst & on_object
        if dense and cfg.shadow_ratio > 0 and kf.rgb is not None and not self._spin_blind:
            # a shadow's edge drags the dense flow; a spin the geometry cannot see needs every match
            relit = lighting_changes(frame.rgb, frame.depth_m, frame.mask, kf.rgb, kf.mask, self.K,
                                     predicted @ invert_pose(kf.ob_in_cam), cfg.shadow_ratio,
                                     cfg.shadow_chroma_tol, cfg.shadow_dilate_px)
            good &= ~relit[cv_, cu]
        if cfg.min_view_cosine > 0:
            good[good] &= (view_cosines(ref_px[good], kf.depth_m, self.K) >= cfg.min_view_cosine) & \
                (view_cosines(cur_px[good], frame.depth_m, self.K) >= cfg.min_view_cosine)
        frame.timings["match"] = (time.perf_counter() - mark) * 1000
        mark = time.perf_counter()
        src, dst = src[good], dst[good]
        frame.matches = (ref_px[good], src[:, 2].copy(), cur_px[good])
        solved = self._solve(src, dst, ref_px[good], cur_px[good], predicted @ invert_pose(kf.ob_in_cam))
        frame.timings["solve"] = (time.perf_counter() - mark) * 1000
        if solved is None:
            return None, visibility
        if occluded and len(solved[1]) < cfg.surprise_min_inliers and geodesic_deg(
                solved[0][:3, :3], (predicted @ invert_pose(kf.ob_in_cam))[:3, :3]) > cfg.surprise_deg:
            return None, visibility  # behind an occluder, far from the prediction on thin support: no answer
        pose = solved[0] @ kf.ob_in_cam
        if not self._plausible(pose):
            return None, visibility
        return pose, visibility

    def _solve(self, src: np.ndarray, dst: np.ndarray, ref_px: np.ndarray, cur_px: np.ndarray,
               predicted_motion: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | None:
        """Relative motion keyframe -> frame from 3D-3D matches, preferring a consistent moving cluster.

        A consensus of static tracks is no evidence when the motion prediction says they should have
        moved (rotation-invariant texture on a turning object): then the frame has no reliable answer.
        Returns (4x4 motion, indices of its inliers, their RMSE in metres), or None.
        """
        cfg = self.config
        moving = np.linalg.norm(cur_px - ref_px, axis=1) >= cfg.static_track_px
        if moving.sum() >= cfg.min_inliers and (~moving).sum() >= cfg.min_inliers:
            subset = np.flatnonzero(moving)
            result = register(src[subset], dst[subset], noise_bound=cfg.noise_bound_m, min_inliers=cfg.min_inliers)
            motion = result.transformation
            if result.success and (geodesic_deg(motion[:3, :3], np.eye(3)) >= cfg.min_motion_deg
                                   or np.linalg.norm(motion[:3, 3]) >= cfg.min_motion_m) \
                    and not self._static_contradiction(motion, predicted_motion):
                return motion, subset[result.inliers], result.inlier_rmse
        result = register(src, dst, noise_bound=cfg.noise_bound_m, min_inliers=cfg.min_inliers)
        if not result.success:
            return None
        if self._static_contradiction(result.transformation, predicted_motion):
            return None
        return result.transformation, result.inliers, result.inlier_rmse

    def _static_contradiction(self, motion: np.ndarray, predicted_motion: np.ndarray) -> bool:
        """The answer turns the object much less than the motion prediction does about the predicted
        axis (relative to the same keyframe) — or backwards: the signature of rotation-invariant
        texture voting for "no rotation"."""
        predicted = Rotation.from_matrix(predicted_motion[:3, :3]).as_rotvec()
        expected = float(np.linalg.norm(predicted))
        if np.degrees(expected) < self.config.min_contradiction_deg:
            return False
        along = float(Rotation.from_matrix(motion[:3, :3]).as_rotvec() @ predicted) / expected
        return along < 0.5 * expected

    def _reset_chain(self, kf: Keyframe) -> None:
        self.chain_image = kf.track_image
        self.chain_px = kf.query_px.copy()
        self.chain_alive = np.ones(len(kf.query_px), bool)

    def _plausible(self, pose: np.ndarray) -> bool:
        previous = self.history[-1]
        rotation = geodesic_deg(pose[:3, :3], previous[:3, :3])
        shift = np.linalg.norm(pose[:3, 3] - previous[:3, 3])
        return bool(rotation <= self.config.max_jump_deg and shift <= self.config.max_jump_m)

    def _relocalise(self, frame: _Frame, predicted: np.ndarray) -> np.ndarray | None:
        """Match SIFT descriptors against the keyframes closest in orientation to the prediction."""
        if len(frame.keypoints) < self.config.min_inliers:
            return None
        dst_all, ok_all = lift(frame.keypoints.points, frame.depth_m, self.K)
        order = sorted(self.keyframes[:-1] if len(self.keyframes) > 1 else self.keyframes,
                       key=lambda kf: geodesic_deg(kf.ob_in_cam[:3, :3], predicted[:3, :3]))
        for kf in order[: self.config.relocalise_candidates]:
            pairs = match_descriptors(kf.keypoints.descriptors, frame.keypoints.descriptors)
            if len(pairs) < self.config.min_inliers:
                continue
            pairs = pairs[ok_all[pairs[:, 1]]]
            src = kf.keypoints_xyz[pairs[:, 0]]
            result = register(src, dst_all[pairs[:, 1]], noise_bound=self.config.noise_bound_m,
                              min_inliers=2 * self.config.min_inliers)
            if result.success and not self._static_contradiction(result.transformation,
                                                                 predicted @ invert_pose(kf.ob_in_cam)):
                pose = result.transformation @ kf.ob_in_cam
                # Repeated print (the same word twice on a label) can fake a rigid cluster: the answer must
                # also agree with the motion prediction.
                if self._plausible(pose) and geodesic_deg(pose[:3, :3], predicted[:3, :3]) \
                        <= self.config.relocalise_max_deviation_deg:
                    return pose
        return None

    def _reacquire(self, frame: _Frame, start: np.ndarray) -> np.ndarray | None:
        """The object's pose when it comes back into view: SIFT matches against every keyframe registered,
        the answer with most inliers (at least twice ``min_inliers``); failing that (low texture), plain
        ICP of the model from ``start`` turned by up to ±90° about each camera axis, the best fit
        (:meth:`_reacquire_geometric`). None if neither finds the object."""
        best = self._reacquire_appearance(frame)
        return best if best is not None else self._reacquire_geometric(frame, start)

    def _cloud_points(self, frame: _Frame) -> np.ndarray | None:
        """The frame's masked depth as a cloud (built once, kept on ``frame.cloud``) and its points [P, 3]
        (camera frame); None when it or the fused model has too few points for ICP."""
        if frame.cloud is None:
            frame.cloud = frame_cloud(frame.depth_m, self.K, frame.mask, self.config.voxel_m)
        if len(frame.cloud.points) < 50 or len(self.model) < 50:
            return None
        return np.asarray(frame.cloud.points)

    def _reacquire_geometric(self, frame: _Frame, start: np.ndarray) -> np.ndarray | None:
        cfg = self.config
        points = self._cloud_points(frame)
        if points is None:
            return None
        centre = start[:3, 3]
        best, best_score = None, (cfg.icp_min_fitness, 0.0)
        for axis in np.eye(3):
            for angle in (0.0, 15.0, -15.0, 30.0, -30.0, 45.0, -45.0, 60.0, -60.0, 90.0, -90.0):
                if angle == 0.0 and axis[0] != 1.0:
                    continue  # the unturned start once
                turn = np.eye(4)
                turn[:3, :3] = Rotation.from_rotvec(np.radians(angle) * axis).as_matrix()
                turn[:3, 3] = centre - turn[:3, :3] @ centre
                pose = icp_to_model(frame.cloud, self.model, turn @ start, cfg.icp_distances_m)
                if not is_rigid(pose, atol=1e-5):
                    continue
                fit, rmse = geometric_fit(points, self.model, pose, cfg.icp_distances_m[-1])
                if (fit, -rmse) > best_score:
                    best, best_score = pose, (fit, -rmse)
        return best

    def _reacquire_appearance(self, frame: _Frame) -> np.ndarray | None:
        if len(frame.keypoints) < self.config.min_inliers:
            return None
        dst_all, ok_all = lift(frame.keypoints.points, frame.depth_m, self.K)
        best, best_inliers = None, 0
        for kf in self.keyframes:
            pairs = match_descriptors(kf.keypoints.descriptors, frame.keypoints.descriptors)
            if len(pairs) < self.config.min_inliers:
                continue
            pairs = pairs[ok_all[pairs[:, 1]]]
            result = register(kf.keypoints_xyz[pairs[:, 0]], dst_all[pairs[:, 1]], noise_bound=self.config.noise_bound_m,
                              min_inliers=2 * self.config.min_inliers)
            if result.success and len(result.inliers) > best_inliers:
                best, best_inliers = result.transformation @ kf.ob_in_cam, len(result.inliers)
        return best

    def _refine(self, frame: _Frame, pose: np.ndarray) -> np.ndarray:
        """ICP-style rounds on the keyframe model — associate at the current estimate, then one joint
        photometric (against the last keyframe) + point-to-plane Levenberg–Marquardt — from ``pose``.

        Correspondences are re-found only between rounds, not inside the solver, so that directions the
        geometry cannot see are not dragged by the partial view's boundary; implausible corrections
        are rejected.
        """
        frame.cloud = frame_cloud(frame.depth_m, self.K, frame.mask, self.config.voxel_m)
        return self._refine_against(frame, pose, self.model, self.keyframes[-1])

    def _refine_against(self, frame: _Frame, pose: np.ndarray, model: ObjectModel, keyframe: Keyframe
                        ) -> np.ndarray:
        """The refinement of :meth:`_refine` against a given model and photometric keyframe."""
        cfg = self.config
        points = np.asarray(frame.cloud.points)
        if len(model) < 50 or len(points) < 50:
            return pose
        # Low texture: the image term would mostly see appearance that stays put (shading, highlights,
        # shadows) and vote for "still", unless those samples are dropped (static_appearance_tol) —
        # then it is used on low-texture frames, lost or not (image_term_low_texture).
        # Lost (textured): no texture evidence supports the start, so the image term would only pull toward "still".
        if frame.low_texture:
            use_image = cfg.image_term_low_texture
        else:
            use_image = not frame.flags & FLAG_LOST
        photometric = keyframe.photometric if use_image else None
        if photometric is not None and frame.low_texture and cfg.static_appearance_tol > 0:
            photometric = drop_static_samples(photometric, frame.photo_image, cfg.static_appearance_tol)
        # Low texture on a symmetric object: its spin comes from a 1-D search over the samples that changed.
        scan_target = None
        if frame.low_texture and cfg.spin_scan_deg > 0 and cfg.static_appearance_tol > 0:
            scan_target = drop_static_samples(keyframe.photometric, frame.photo_image, cfg.static_appearance_tol)
        corners = np.asarray(model.cloud.get_axis_aligned_bounding_box().get_box_points())
        refined = pose
        for round_index, gate in enumerate(cfg.icp_distances_m):
            frame_idx, model_idx, fitness = associate(points, model, refined, gate)
            if fitness < cfg.icp_min_fitness or len(frame_idx) < 10:
                frame.flags |= FLAG_ICP_REJECTED
                return pose
            geometric = GeometricTarget(points[frame_idx], model.points[model_idx], model.normals[model_idx])
            # A lost frame's start is the motion prediction: hold it firmly where geometry is blind
            # (lost_anchor = unobservable), or in every direction (all).
            lost = bool(frame.flags & FLAG_LOST)
            anchor = cfg.anchor_points_lost if lost and cfg.lost_anchor == "all" else cfg.anchor_points
            blind = unobservable_anchor(refined, geometric, cfg.anchor_points_lost, cfg.geometric_sigma_m,
                                        cfg.lost_observable_ratio, cfg.lost_observable_ratio_translation) \
                if lost and cfg.lost_anchor == "unobservable" else None
            # Coarse-to-fine image levels in the first round; later rounds only polish at the finest.
            levels = cfg.photometric_blur_px if round_index == 0 else cfg.photometric_blur_px[-1:]
            image_target = photometric
            if frame.low_texture and photometric is not None and cfg.static_appearance_tol > 0:
                # Few informative samples: blurred, the static appearance around them takes over again.
                levels = cfg.photometric_blur_px[-1:]
                if round_index == 0 and len(cfg.icp_distances_m) > 1:
                    image_target = None  # geometry first: a shift left in the start would read as spin
            last_round = round_index == len(cfg.icp_distances_m) - 1
            if last_round:  # after a geometric round: a shift left in the start would read as spin
                axis = blind_rotation_axis(refined, geometric, cfg.lost_observable_ratio)
                frame.spin_blind = axis is not None
                if axis is not None and scan_target is not None and len(scan_target) >= cfg.spin_scan_min_samples:
                    frame.blind_axis = axis[0]
                    target, image, reference = self._spin_comparison(frame, refined, axis, keyframe, scan_target)
                    gain = cfg.spin_scan_min_gain if reference is None else cfg.spin_print_min_gain
                    refined, _ = spin_scan(refined, self.K, target, image, axis, cfg.spin_scan_deg,
                                           cfg.spin_scan_step_deg, cfg.photometric_blur_px[-1], gain,
                                           cfg.spin_scan_min_distinct)
            result = align(refined, self.K, image_target, frame.photo_image, geometric, cfg.geometric_sigma_m,
                           levels, cfg.refine_iterations, anchors_obj=corners, anchor_points=anchor,
                           blind_anchor=blind)
            refined = result.ob_in_cam
        correction_deg = geodesic_deg(refined[:3, :3], pose[:3, :3])
        correction_m = np.linalg.norm(refined[:3, 3] - pose[:3, 3])
        if correction_deg > cfg.icp_max_correction_deg or correction_m > cfg.icp_max_correction_m:
            frame.flags |= FLAG_ICP_REJECTED
            return pose
        return refined

    def _spin_comparison(self, frame: _Frame, pose: np.ndarray, axis: tuple[np.ndarray, np.ndarray],
                         keyframe: Keyframe, plain: PhotometricTarget
                         ) -> tuple[PhotometricTarget, np.ndarray, Keyframe | None]:
        """What the spin scan compares: the frame's print image with the print-image samples of a keyframe
        turned ``spin_scan_gap_deg`` back (against a wider gap a small lag per frame cannot hide in the
        scan's resolution) when print images apply, else ``plain`` with the frame's image; and that
        keyframe (None for plain images)."""
        cfg = self.config
        if cfg.spin_print_frames <= 0 or keyframe is not self.keyframes[-1]:
            return plain, frame.photo_image, None
        printed = self._print_image(frame, pose, axis)
        reference = self._spin_reference(pose)
        if printed is None or reference.spin_target is None:
            return plain, frame.photo_image, None
        return drop_static_samples(reference.spin_target, printed, cfg.spin_print_static_tol), printed, reference

    def _print_image(self, frame: _Frame, pose: np.ndarray, axis: tuple[np.ndarray, np.ndarray]
                     ) -> np.ndarray | None:
        """The frame's print image against the median of the last ``spin_print_frames`` keyframes, each
        shifted so that a point of the spin axis (camera frame, at ``pose``) lands where it does in the
        frame; None unless enough keyframes kept their grey image and each differs from ``pose`` by a
        rotation about the axis (off-axis part under 3°: only a pure spin keeps the shading in place)."""
        count = self.config.spin_print_frames
        recent = [kf for kf in self.keyframes[-count:] if kf.gray is not None]
        if len(recent) < max(3, count // 2):
            return None
        direction, on_axis_cam = axis
        for kf in recent:
            rotvec = Rotation.from_matrix(pose[:3, :3] @ kf.ob_in_cam[:3, :3].T).as_rotvec()
            if np.degrees(np.linalg.norm(rotvec - (rotvec @ direction) * direction)) > 3.0:
                return None
        box = mask_box(frame.mask)
        if box is None:
            return None
        on_axis_obj = transform_points(invert_pose(pose), on_axis_cam[None])
        centre = project(on_axis_cam[None], self.K)[0]
        shifts = [centre - project(transform_points(kf.ob_in_cam, on_axis_obj), self.K)[0] for kf in recent]
        background = static_background([kf.gray for kf in recent] + [frame.gray], shifts + [np.zeros(2)], box)
        frame.print_image = print_image(frame.gray, background, box, self.config.normalise_sigma_px)
        return frame.print_image

    def _spin_reference(self, pose: np.ndarray) -> Keyframe:
        """The latest of the last ``spin_scan_lookback`` keyframes turned at least ``spin_scan_gap_deg``
        from ``pose``, else the last keyframe."""
        cfg = self.config
        if cfg.spin_scan_gap_deg > 0:
            for kf in reversed(self.keyframes[-cfg.spin_scan_lookback:]):
                if geodesic_deg(kf.ob_in_cam[:3, :3], pose[:3, :3]) >= cfg.spin_scan_gap_deg:
                    return kf
        return self.keyframes[-1]

    def _edge_to(self, frame: _Frame, pose: np.ndarray) -> EdgeMatches | None:
        """Matches previous keyframe -> this one for the pose graph.

        ``pgo.consecutive_edges = estimated`` (default): the previous keyframe's query points moved by the
        refined relative pose — the refinement is more precise than the raw tracks (LK lags on curved
        surfaces), so the chain keeps its accuracy and PGO only spreads the loop's discrepancy along it.
        ``tracked``: the raw tracked matches (that fallback to estimated where tracking gave none)."""
        if not self.keyframes:
            return None
        prev = self.keyframes[-1]
        i, j = len(self.keyframes) - 1, len(self.keyframes)
        limit = self.config.pgo.max_matches_per_edge
        tracked = self.config.pgo.consecutive_edges == "tracked"
        if tracked and frame.matches is not None and len(frame.matches[0]) >= self.config.min_inliers:
            src, depth, dst = frame.matches
        elif len(prev.query_xyz):
            motion = pose @ invert_pose(prev.ob_in_cam)
            src, depth = prev.query_px, prev.query_xyz[:, 2]
            dst = project(transform_points(motion, prev.query_xyz), self.K)
        else:
            return None
        step = max(1, int(np.ceil(len(src) / limit)))
        return EdgeMatches(i, j, np.asarray(src[::step], np.float64), np.asarray(depth[::step], np.float64),
                           np.asarray(dst[::step], np.float64))

    def _close_loop(self, frame: _Frame) -> bool:
        """Detect a loop back to the canonical keyframe; once found, wait while the turn keeps coming
        closer to the canonical view, then close at the nearest keyframe (a loop edge across a smaller
        view change is more precise). True if a loop closed on this keyframe."""
        cfg = self.config
        canon_index = self.loop.canonical
        if canon_index >= len(self.keyframes) - 1:
            return False
        canon, current = self.keyframes[canon_index], self.keyframes[-1]
        distance = self.loop.distance_deg(canon.ob_in_cam, current.ob_in_cam)
        if self._pending_loop is not None:
            if distance < self._pending_loop[0]:
                self._pending_loop = None  # still approaching: re-measure at this keyframe below
            else:
                return self._finish_pending_loop()
        low = float(np.mean([kf.low_texture for kf in self.keyframes]))
        if not self.loop.should_measure(canon.ob_in_cam, current.ob_in_cam, low) or len(canon.query_px) == 0:
            return False
        motion = current.ob_in_cam @ invert_pose(canon.ob_in_cam)
        predicted = project(transform_points(motion, canon.query_xyz), self.K)
        tracked, ok = track_points(canon.track_image, frame.track_image, canon.query_px, predicted,
                                   window=cfg.lk_window_px, fb_threshold_px=cfg.fb_threshold_px)
        h, w = frame.mask.shape
        inside = (predicted[:, 0] >= 0) & (predicted[:, 0] < w) & (predicted[:, 1] >= 0) & (predicted[:, 1] < h)
        cu = np.clip(np.round(tracked[:, 0]).astype(int), 0, w - 1)
        cv_ = np.clip(np.round(tracked[:, 1]).astype(int), 0, h - 1)
        ok &= inside & frame.mask[cv_, cu]
        if not self.loop.triggers(canon.ob_in_cam, current.ob_in_cam, float(ok.mean())):
            return False
        self._pending_loop = (distance, len(self.keyframes) - 1, frame, tracked, ok)
        if distance <= cfg.keyframe_rotation_deg / 2:
            return self._finish_pending_loop()  # as close as keyframes get
        return False

    def finish(self) -> dict[int, np.ndarray]:
        """Close a loop still waiting at the end of the sequence; returns the corrected keyframe poses
        (frame index -> 4x4), empty if nothing changed. Call once after the last frame."""
        self.corrections = {}
        if self._pending_loop is not None:
            self._finish_pending_loop()
        return {i: new for i, (_, new) in self.corrections.items()}

    def close_loops_offline(self, keyframes: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
                            ) -> dict[int, np.ndarray]:
        """``pgo.offline``: loop closure over a finished run's keyframe pool, without tracking again.

        ``keyframes``: ``(index, rgb, depth_m, mask, ob_in_cam)`` of every stored keyframe, in order. They
        are replayed through the online loop search and pose graph: each enters at its stored pose carried
        by the corrections made so far (it keeps its stored pose relative to the previous keyframe, as
        tracking would have given it). Returns the keyframes whose pose changed (frame index -> 4x4).
        The replay replaces this tracker's state; use a fresh tracker for it.
        """
        self._reset_keyframe_state()
        stored: dict[int, np.ndarray] = {}
        for index, rgb, depth_m, mask, pose in keyframes:
            pose = np.asarray(pose, np.float64)
            if self.keyframes:
                previous = self.keyframes[-1]
                carried = previous.ob_in_cam @ invert_pose(stored[previous.index]) @ pose
            else:
                carried = pose
            stored[index] = pose
            frame = self._prepare(rgb, depth_m, mask, 0)
            self._add_keyframe(index, frame, carried, feed_splats=False)
            self._close_loop(frame)
        if self._pending_loop is not None:
            self._finish_pending_loop()
        self.corrections = {}
        return {kf.index: kf.ob_in_cam.copy() for kf in self.keyframes
                if np.abs(kf.ob_in_cam - stored[kf.index]).max() > 1e-12}

    def _finish_pending_loop(self) -> bool:
        """Optimise the keyframe pose graph with the pending loop edge; re-express every keyframe (and
        the fused model) and record the corrections. True if the loop edge survived verification."""
        cfg = self.config
        _, node, frame, tracked, ok = self._pending_loop
        self._pending_loop = None
        canon_index = self.loop.canonical
        canon, closing_kf = self.keyframes[canon_index], self.keyframes[node]
        edges = [kf.edge for kf in self.keyframes[1:] if kf.edge is not None]
        step = max(1, int(np.ceil(ok.sum() / cfg.pgo.max_matches_per_edge)))
        src_px, src_xyz = canon.query_px[ok][::step], canon.query_xyz[ok][::step]
        if cfg.pgo.closing_edge == "refined":
            # The closing keyframe refined against the canonical keyframe alone (its cloud and image):
            # the loop's relative pose without the chain's drift, as precise as the tracker's refinement.
            canon_model = ObjectModel(cfg.voxel_m)
            canon_model.add(frame_cloud(canon.depth_m, self.K, canon.mask, cfg.voxel_m), canon.ob_in_cam)
            flags = frame.flags
            closed_pose = self._refine_against(frame, closing_kf.ob_in_cam, canon_model, canon)
            frame.flags = flags  # a rejected closing refinement is not a flag of the frame itself
            dst_px = project(transform_points(closed_pose @ invert_pose(canon.ob_in_cam), src_xyz), self.K)
        else:
            dst_px = tracked[ok][::step]
        closing = EdgeMatches(canon_index, node, src_px.astype(np.float64), src_xyz[:, 2].astype(np.float64),
                              np.asarray(dst_px, np.float64))
        poses = np.stack([kf.ob_in_cam for kf in self.keyframes])
        result = optimise_pose_graph(poses, edges + [closing], self.K, kernel=cfg.pgo.kernel,
                                     deltas_px=cfg.pgo.deltas_px, iterations=cfg.pgo.iterations,
                                     drift_deg_per_keyframe=cfg.pgo.drift_deg_per_keyframe,
                                     min_gate_deg=cfg.pgo.min_gate_deg)
        self.loop.closed(len(self.keyframes) - 1)
        if not result.edges_kept[-1]:
            return False  # the closing edge failed verification: nothing to correct
        current = self.keyframes[-1]
        self.corrections = {kf.index: (kf.ob_in_cam.copy(), result.poses[k]) for k, kf in enumerate(self.keyframes)}
        self.model = ObjectModel(cfg.voxel_m)
        for k, kf in enumerate(self.keyframes):
            kf.ob_in_cam = result.poses[k].copy()
            self.model.add(frame_cloud(kf.depth_m, self.K, kf.mask, cfg.voxel_m), kf.ob_in_cam)
        old_current = self.corrections[current.index][0]
        self.history = [current.ob_in_cam @ invert_pose(old_current) @ p for p in self.history]
        self._coasting = None  # camera-frame velocity of the old poses
        return True

    def _verify_geometry(self, frame: _Frame, pose: np.ndarray, predicted: np.ndarray) -> np.ndarray:
        """A lost or re-localised frame's pose checked against plain point-to-plane ICP from the motion
        prediction: the ICP pose replaces it when it fits the model clearly better (more points within the
        finest gate, or the same share much closer) than ICP started from the tracker's pose does — the
        tracker's pose sits in a basin the geometry contradicts (a re-localisation jump). Where the geometry
        cannot tell the two apart (a can's spin) the tracker's pose stays; RMSE differences below half the
        point-to-plane noise (``geometric_sigma_m``) do not count."""
        cfg = self.config
        found = self._icp_from_prediction(frame, predicted)
        if found is None:
            return pose
        points, icp_pose = found
        # The candidate's own basin: ICP from it keeps what the geometry cannot see (a can's spin) at the
        # candidate's value, so only a basin the geometry contradicts loses.
        own_basin = icp_to_model(frame.cloud, self.model, pose, cfg.icp_distances_m)
        gate = cfg.icp_distances_m[-1]
        fit, rmse = geometric_fit(points, self.model, own_basin, gate)
        icp_fit, icp_rmse = geometric_fit(points, self.model, icp_pose, gate)
        closer = icp_rmse < cfg.verify_rmse_ratio * rmse and rmse - icp_rmse > 0.5 * cfg.geometric_sigma_m
        if icp_fit > fit + cfg.verify_fitness_margin or (icp_fit >= fit - 0.01 and closer):
            frame.flags |= FLAG_GEOMETRY_OVERRULED
            return self._keep_blind_spin(points, icp_pose, pose)
        return pose

    def _icp_from_prediction(self, frame: _Frame, predicted: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(the frame's points, plain point-to-plane ICP of the model from the motion prediction), or None
        when there is too little to align or the ICP pose is not rigid or not plausible."""
        points = self._cloud_points(frame)
        if points is None:
            return None
        pose = icp_to_model(frame.cloud, self.model, predicted, self.config.icp_distances_m)
        if not is_rigid(pose, atol=1e-5) or not self._plausible(pose):
            return None
        return points, pose

    def _verify_silhouette(self, frame: _Frame, pose: np.ndarray, predicted: np.ndarray) -> np.ndarray:
        """The pose checked against the frame's given mask: where the geometry and the texture are both blind
        to a motion (a face-on box sliding along its stripes), the model's outline is not. When the model at
        ``pose`` leaves the mask (and the occluder in front of it) by ``silhouette_margin`` more of its points
        than ICP started from the motion prediction does, and that ICP fits the geometry as well, it
        replaces the pose (its spin about an axis the geometry cannot see stays the tracker's)."""
        cfg = self.config
        if len(self.model) < 50:
            return pose
        allowed = allowed_region(frame.mask, frame.occluder, cfg.silhouette_tolerance_px)
        share = outside_share(self.model.points, pose, self.K, allowed)
        if share <= cfg.silhouette_margin:
            return pose
        found = self._icp_from_prediction(frame, predicted)
        if found is None:
            return pose
        points, candidate = found
        if outside_share(self.model.points, candidate, self.K, allowed) > share - cfg.silhouette_margin:
            return pose
        gate = cfg.icp_distances_m[-1]
        if geometric_fit(points, self.model, candidate, gate)[0] < \
                geometric_fit(points, self.model, pose, gate)[0] - cfg.verify_fitness_margin:
            return pose  # the geometry contradicts the prediction's basin
        frame.flags |= FLAG_SILHOUETTE_OVERRULED
        return self._keep_blind_spin(points, candidate, pose)

    def _keep_blind_spin(self, points: np.ndarray, geometric_pose: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """``geometric_pose`` turned about the rotation its geometry cannot see (a can's axis) to ``pose``'s
        angle about it: the geometry decides what it sees, the tracker's answer the rest."""
        frame_idx, model_idx, _ = associate(points, self.model, geometric_pose, self.config.icp_distances_m[-1])
        if len(frame_idx) < 10:
            return geometric_pose
        target = GeometricTarget(points[frame_idx], self.model.points[model_idx], self.model.normals[model_idx])
        axis = blind_rotation_axis(geometric_pose, target, self.config.lost_observable_ratio)
        if axis is None:
            return geometric_pose
        direction, point = axis
        angle = float(Rotation.from_matrix(pose[:3, :3] @ geometric_pose[:3, :3].T).as_rotvec() @ direction)
        turn = Rotation.from_rotvec(angle * direction).as_matrix()
        spin = np.eye(4)
        spin[:3, :3], spin[:3, 3] = turn, point - turn @ point
        return spin @ geometric_pose

    def _confidence(self, frame: _Frame, pose: np.ndarray) -> float:
        """Share of the frame's masked points within the finest ICP gate of the fused model at ``pose``,
        times 0.6 for a re-localised and 0.3 for a lost (predicted) frame (``FrameResult.confidence``)."""
        if frame.cloud is None:
            frame.cloud = frame_cloud(frame.depth_m, self.K, frame.mask, self.config.voxel_m)
        _, _, fitness = associate(np.asarray(frame.cloud.points), self.model, pose, self.config.icp_distances_m[-1])
        weight = 0.3 if frame.flags & FLAG_LOST else 0.6 if frame.flags & FLAG_RELOCALISED else 1.0
        return float(fitness * weight)

    def _frame_complexity(self, frame: _Frame) -> float:
        """Geometric complexity (mean local curvature) of the frame's masked depth."""
        if frame.cloud is None:
            frame.cloud = frame_cloud(frame.depth_m, self.K, frame.mask, self.config.voxel_m)
        return geometric_complexity(frame.cloud, self.config.complexity_radius_m)

    def _refine_splat(self, frame: _Frame, pose: np.ndarray) -> np.ndarray:
        """3DGS render-and-compare of a new keyframe against the earlier keyframes' Gaussians."""
        refined, result, accepted = self.splats.refine(frame.rgb, frame.depth_m, frame.mask, pose)
        if result is not None:
            frame.flags |= FLAG_GS_REFINED if accepted else FLAG_GS_REJECTED
        return refined

    def _add_keyframe(self, index: int, frame: _Frame, pose: np.ndarray, complexity: float | None = None,
                      feed_splats: bool = True) -> Keyframe:
        cfg = self.config
        if complexity is None:
            complexity = self._frame_complexity(frame)
        cloud = frame.cloud
        xyz, valid = lift(frame.keypoints.points, frame.depth_m, self.K)
        keypoints = frame.keypoints.subset(valid)
        xyz = xyz[valid]
        candidates = _unique_points(np.concatenate([keypoints.points, corner_points(frame.gray, frame.mask,
                                                                                     cfg.max_query_points)]))
        query_xyz, valid = lift(candidates, frame.depth_m, self.K)
        valid &= informative_points(candidates, frame.gray, frame.mask, cfg.min_silhouette_px, cfg.min_eigen_ratio)
        query_px = candidates[valid][: cfg.max_query_points]
        query_xyz = query_xyz[valid][: cfg.max_query_points]
        tensors = structure_tensors(frame.gray, query_px)
        kf = Keyframe(index, pose.copy(), frame.track_image, frame.dense_image, frame.depth_m, frame.mask, keypoints,
                      xyz, query_px, query_xyz, tensors,
                      sample_target(frame.photo_image, frame.depth_m, frame.mask, self.K, pose, cfg.photometric_points),
                      frame.low_texture, complexity, self._edge_to(frame, pose))
        if cfg.shadow_ratio > 0:
            kf.rgb = frame.rgb
        if cfg.spin_print_frames > 0 and cfg.spin_scan_deg > 0:
            kf.gray = frame.gray
            if frame.print_image is not None:
                kf.spin_target = sample_target(frame.print_image, frame.depth_m, frame.mask, self.K, pose,
                                               cfg.photometric_points)
        self.keyframes.append(kf)
        if feed_splats and (cfg.splat.applies(complexity) or (cfg.splat.mode == "auto" and not self.splats)):
            # Keyframes of smooth geometry (and the first one) feed the render-and-compare pool.
            self.splats.add(index, frame.rgb, frame.depth_m, frame.mask, pose)
        self.model.add(cloud, pose)
        self._reset_chain(kf)
        return kf

    def _result(self, frame: _Frame, pose: np.ndarray, keyframe: bool, complexity: float, start: float
                ) -> FrameResult:
        frame.timings["total"] = (time.perf_counter() - start) * 1000
        if self._spin_blind:  # stored, so that a resume restores it
            frame.flags |= FLAG_SPIN_BLIND
        return FrameResult(ob_in_cam=pose, keyframe=keyframe, appearance_complexity=frame.complexity,
                           geometric_complexity=complexity, flags=frame.flags, timings_ms=dict(frame.timings),
                           confidence=frame.confidence,
                           mask=frame.mask, occluder=frame.occluder,
                           corrected_keyframes={i: new for i, (_, new) in self.corrections.items()})


def _mean_motion(poses: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(camera-frame rotation vector, object-centre displacement) per frame from the first to the last pose."""
    steps = len(poses) - 1
    motion = poses[-1] @ invert_pose(poses[0])  # camera-frame motion over the window
    rotvec = Rotation.from_matrix(motion[:3, :3]).as_rotvec() / steps
    return rotvec, (poses[-1][:3, 3] - poses[0][:3, 3]) / steps


def _object_centroid(depth_m: np.ndarray, mask: np.ndarray, K: np.ndarray, stride: int = 4) -> np.ndarray | None:
    """Camera-frame centroid (metres) of the masked depth pixels (every ``stride``-th), or None."""
    v, u = np.nonzero(mask & (depth_m > 0))
    if len(u) == 0:
        return None
    v, u = v[::stride], u[::stride]
    z = depth_m[v, u]
    return np.array([np.mean((u - K[0, 2]) * z / K[0, 0]), np.mean((v - K[1, 2]) * z / K[1, 1]), np.mean(z)])


def _observable_deg(motion: np.ndarray, blind_axis: np.ndarray | None) -> float:
    """Rotation of the 4x4 ``motion`` (degrees), without its component about the unit ``blind_axis``."""
    rotvec = Rotation.from_matrix(motion[:3, :3]).as_rotvec()
    if blind_axis is not None:
        rotvec = rotvec - (rotvec @ blind_axis) * blind_axis
    return float(np.degrees(np.linalg.norm(rotvec)))


def _unique_points(points: np.ndarray, min_distance_px: float = 2.0) -> np.ndarray:
    """Drop points within ``min_distance_px`` of an earlier one (SIFT repeats a keypoint per orientation)."""
    if len(points) == 0:
        return points
    cells = np.round(points / min_distance_px).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    return points[np.sort(first)]
