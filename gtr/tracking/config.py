"""The online tracker's settings: every threshold in one dataclass (metres, pixels, degrees).

Hydra's ``tracker`` and ``refine`` groups override them (``workflows.track.tracker_config``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from gtr.tracking.occlusion import PropagationConfig
from gtr.splat.keyframes import SplatRefineConfig
from gtr.pgo.loop import PGOConfig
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
    refine_repeat_rounds: int = 4           # dense-matched frames: extra association rounds at a gate while the
                                            # pose still moves (not where the geometry is blind to a spin the
                                            # model revolves about) ...
    refine_repeat_deg: float = 0.2          # ... by more than this rotation ...
    refine_repeat_m: float = 0.0005         # ... or this translation in its round
    image_term_low_texture: bool = False    # keep the photometric term on low-texture frames
    image_term_max_complexity: float = 0.0  # textured frames: no photometric term where the keyframe's geometric
                                            # complexity is above this and the geometry sees every rotation
                                            # (it holds the pose; 0 = off)
    static_appearance_tol: float = 0.6      # drop keyframe samples the frame repeats at the same pixel (0 = off)
    static_retry_spin_deg: float = 0.0      # textured frames: where the refinement turned the spin (about the axis the
                                            # geometry is blind to) more than this from the tracked pose, refine again
                                            # without the static samples (0 = off)
    spin_scan_deg: float = 8.0              # low texture + a blind rotation: 1-D photometric search ± this (0 = off)
    spin_scan_step_deg: float = 0.5
    spin_scan_min_gain: float = 0.1         # ... kept when it lowers the cost by this share of the start's
    spin_scan_min_distinct: float = 0.3     # ... and lies this share below the scan's median cost
    spin_scan_min_samples: int = 30         # ... changed samples it needs
    spin_scan_min_revolution: float = 0.95  # ... only where this share of the model turns onto itself about the axis
    spin_print_frames: int = 8              # ... compares print images: each divided by the median of this many
                                            #     recent keyframes (static shading removed); 0 = plain images
    spin_print_static_tol: float = 0.3      # ... print images: drop samples the frame repeats at the same pixel
    spin_print_min_gain: float = 0.05       # ... print images: the scan's answer lowers the cost by this share
    spin_scan_gap_deg: float = 16.0         # ... print images: against the latest keyframe turned this far
    spin_scan_lookback: int = 20            # ... among this many recent keyframes (else the last one)
    spin_scan_static_exclusion_deg: float = 1.5  # ... ignores ± this about the angle where the frame's static
                                            #     appearance lines up with the compared keyframe's (0 = off)
    spin_scan_holds: bool = True            # ... an answer holds the blind rotation in the align after it
    spin_scan_lost: int = 5                 # ... also on textured lost frames (no correspondence answer) while
                                            #     fewer than this many poses are known (no motion to coast on;
                                            #     0 = low-texture frames only)
    verify_geometry: bool = True            # lost / re-localised poses must fit the model as well as ICP does
    verify_fitness_margin: float = 0.05     # ... ICP from the prediction wins by this much more fitness
    verify_rmse_ratio: float = 0.8          # ... or, at equal fitness, by this ratio of inlier RMSE
    verify_rejected: bool = True            # ... also poses whose refinement was rejected (no geometric support)
    verify_jump_deg: float = 0.0            # ... also poses this far (°) from the motion prediction (0 = off)
    silhouette_margin: float = 0.02         # given masks: a pose whose model leaves the mask (share of points) by
                                            # this much more than ICP from the prediction does is replaced (0 = off)
    silhouette_tolerance_px: int = 3        # ... mask (and occluder) grown by this much first
    silhouette_propagated: bool = True      # ... and propagated masks too (first-mask-only tracking; session 34:
                                            # their depth-cut object pixels stay put when the pose slides)
    geometric_sigma_m: float = 0.001        # point-to-plane noise of the refinement
    anchor_points_lost: float = 1000.0
    anchor_points: float = 5.0              # weak tie of the refinement to its start (unobservable directions)
    complexity_radius_m: float = 0.01
    complexity_smoothing_m: float = 0.0016  # geometric complexity on the depth under a bilateral filter of this
                                            # width on the object (2 px at 0.5 m, 640x480; session 38: on raw
                                            # noisy depth every class's median is 0.05-0.07); 0 = raw depth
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
                                            #     (the motion changed) stops the blind coasting (0 = never) ...
    coast_break_occluded: bool = False      # ... judged on frames flagged occluded too (false: a sliver's
                                            #     geometry says little about the motion; true before session 39)
    coast_rate_from_scans: bool = False     # ... a lost frame whose spin scan answered re-sets the coasting rate
                                            #     from the last coast_window poses, that frame included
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
