"""Settings of the offline spin graph (``spin=`` config group) and one keyframe as it reads it.

Their meanings: ``gtr.pgo.spin`` and the README's "Spin graph". Degrees, metres; poses object-in-camera
4x4 (OpenCV camera).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
    axis_prefixes: tuple[float, ...] = (0.5, 0.25)   # no axis in the whole run's model: try these first shares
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
    still_off_axis_deg: float = 0.3   # a step this little off the axis is a possible spin whatever its turn
    background_views: int = 24        # static shading: median of up to this many pure-spin partners
    min_background_views: int = 6
    sigma_px: float = 2.0             # local normalisation of the print image
    min_strip_share: float = 0.5      # where every kind of strip declines: the print strips again without those
                                      # with fewer bins than this share of the keyframes' 90th percentile
                                      # (slivers a hand leaves; 0: no second try) ...
    sliver_retry_coverage: float = 0.8  # ... kept where its pairs span at least this share of the turn
    min_strip_contrast: float = 0.6   # where that declines too: again without the strips whose RMS is under this
                                      # share of the keyframes' 90th percentile (blank views of a banded print;
                                      # 0: no such try; session 41)
    min_overlap: float = 0.3          # a pair's strips overlap in this share of the smaller one's bins at the peak
    min_ncc: float = 0.35             # the correlation peak ...
    min_margin: float = 0.08          # ... beats every other local maximum more than ``exclusion_deg`` away by this
    exclusion_deg: float = 2.0
    static_template: bool = False     # subtract the strips' median at the same camera angle
    static_exclusion_deg: float = 3.0  # ignore the correlation where camera-fixed appearance lines up
    min_pair_contrast: float = 0.0    # print strips: no pair of two strips whose RMS is under this share of the p90
    still_pairs: bool = True          # measure pairs the tracker turned less than twice that too (session 30)
    shape_pairs: bool = True          # where the print declines: the graph on each keyframe's shape strip, its
    shape_row_off_m: float = 0.006    # points out of the radius profile by more than ``shape_min_residual_m``
    shape_min_residual_m: float = 0.004  # on the heights where over ``max_row_off_profile`` of the cells lie
    shape_clip_m: float = 0.02        # this far off (a nozzle), binned by how far out up to ``shape_clip_m``
    shape_min_bins: int = 20          # (those beyond in the last bin); at least this many bins occupied
    shape_max_band_share: float = 0.5  # a strip row occupied over more than this share of the view's angles,
    shape_max_width_deg: float = 90.0  # or more than this, is a band round the axis (a can's rim): left empty
    shape_max_view_deg: float = 45.0  # shape pairs only between keyframes the tracker turned at most this apart
                                      # (mod 360°): a protrusion seen from two sides shows two parts of it
    band_pass_pairs: bool = True      # where print and shape decline: the print strips again, band-passed in
    band_pass_deg: tuple[float, float] = (1.5, 8.0)   # angle (Gaussian sigmas: this fine minus this coarse)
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
    align_max_deg: float = 20.0       # ... and by at most this (an end-on view's mantle can fit a perpendicular axis)

    def __post_init__(self) -> None:
        if self.rate_of not in ("turn", "correction"):
            raise ValueError(f"spin.rate_of must be turn or correction, got {self.rate_of!r}")
        object.__setattr__(self, "kernel_deg", tuple(float(k) for k in self.kernel_deg))
        object.__setattr__(self, "axis_prefixes", tuple(float(k) for k in self.axis_prefixes))
        object.__setattr__(self, "band_pass_deg", tuple(float(k) for k in self.band_pass_deg))
        if len(self.band_pass_deg) != 2 or not 0 < self.band_pass_deg[0] < self.band_pass_deg[1]:
            raise ValueError(f"spin.band_pass_deg must be [fine, coarse] with 0 < fine < coarse, "
                             f"got {list(self.band_pass_deg)}")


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
