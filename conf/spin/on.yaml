# The offline spin graph (gtr/pgo/spin.py): after tracking, an axis-symmetric object's turn about its axis is
# re-measured from every keyframe's unwrapped print and the keyframes corrected (README "Spin graph").
enabled: true
min_low_texture: 0.5       # only where this share of keyframes was low-texture (the tracker had no points)
min_axis_fit: 0.95         # a surface of revolution: this share of the mantle within 1.5 mm of the radius profile
axis_fit_sigmas: 3.0       # ... or within this many robust sigma of its residuals, if wider (depth noise)
axis_ratio: 0.02           # the fused model is axis-symmetric: its weakest rotation below this share
voxel_m: 0.004
bin_deg: 1.0               # unwrapped strips: angle bins (degrees) ...
bin_m: 0.002               # ... and height bins (metres)
min_facing: 0.35           # surface facing the camera at least this much (cosine)
erode_px: 3
recentre: true             # each keyframe's axis offset fitted to its own surface
trim_deg: 8.0              # the strip's first and last degrees dropped (silhouette, terminator)
pure_spin_deg: 3.0         # keyframes that differ by a rotation about the axis (off-axis part below this)
max_off_axis_share: 0.5    # ... and, for the constant-rate prior, off-axis part at most this share of the turn
background_views: 24       # static shading = median of up to this many of them
min_background_views: 6
sigma_px: 2.0
min_overlap: 0.3           # pairs overlap in this share of the smaller strip at the peak
min_ncc: 0.35
min_margin: 0.08           # the peak beats any other more than exclusion_deg away by this
exclusion_deg: 2.0         # (every other local maximum of the correlation)
static_template: false     # subtract the strips' median at the same camera angle (over-corrects: off)
static_exclusion_deg: 3.0  # the shift where camera-fixed appearance lines up is ignored
min_coverage: 0.5          # the pairs kept (near, far within their gate) span at least this share of the pure-spin keyframe intervals
min_near_agreement: 0.96   # ... and this share of them lie within 3 deg of the solution (else declined)
near_keyframes: 6          # pairs up to this far apart set the corrections ...
far_gate_deg: 5.0          # ... farther ones must agree within max(far_gate_deg,
far_gate_per_keyframe: 0.3 #    far_gate_per_keyframe x keyframes apart)
far_gate_per_gap_deg: 1.5  #    + this per turning keyframe interval between them that no near pair spans
rate_of: turn              # the constant-rate prior holds the corrected turn (turn) or the correction (correction)
rate_weight: 4.0           # constant-rate prior over pure-spin keyframes
hold_weight: 1.0           # elsewhere (the tilt): no turn about the axis
kernel_deg: [60.0, 30.0, 15.0, 8.0, 4.0, 2.0]
min_measured: 3
