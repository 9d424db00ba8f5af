# Refinement: ICP-style rounds on the fused keyframe model (associate, then a joint photometric (warped
# last keyframe, locally normalised) + point-to-plane Levenberg-Marquardt on the pose). refine=icp never
# runs 3DGS render-and-compare; refine=auto adds it on smooth keyframes; refine=gs on every keyframe.
refine_all_frames: true          # the paper refines keyframes only; false reproduces that
voxel_m: 0.003
icp_distances_m: [0.01, 0.004]
icp_min_fitness: 0.3
icp_max_correction_deg: 8.0
icp_max_correction_m: 0.02
photometric_points: 1500
image_term_low_texture: false   # photometric term on low-texture frames too (measured worse: dev boxes)
static_appearance_tol: 0.6      # low texture: drop keyframe samples the frame repeats at the same pixel
spin_scan_deg: 8.0              # ... and search a symmetric object's spin over ± this on what changed
spin_scan_step_deg: 0.5
spin_scan_min_gain: 0.1
spin_scan_min_distinct: 0.3
spin_scan_min_samples: 30
spin_print_frames: 8            # > 0: scan print images (divided by the median of this many keyframes)
spin_print_static_tol: 0.3
spin_print_min_gain: 0.05
spin_scan_gap_deg: 16.0         # print images: against the latest keyframe turned this far back
spin_scan_lookback: 20
spin_scan_static_exclusion_deg: 1.5  # the scan ignores ± this about the angle where static appearance lines up
spin_scan_holds: true           # a scan answer holds the blind rotation in the align after it
verify_geometry: true           # lost / re-localised poses checked against ICP from the prediction
verify_fitness_margin: 0.05
verify_rmse_ratio: 0.8
silhouette_margin: 0.02         # given masks: a pose whose model leaves the mask by this share more than ICP from the prediction is replaced (0 = off)
silhouette_tolerance_px: 3
photometric_blur_px: [3.0, 1.0]
refine_iterations: 5
geometric_sigma_m: 0.001
anchor_points: 5.0
anchor_points_lost: 1000.0
lost_anchor: unobservable        # lost frames hold the prediction only in the directions
lost_observable_ratio: 0.05      # the geometry cannot see (eigenvalue share of JᵀJ below this), or in all
lost_observable_ratio_translation: 0.01  # the bar for translation-like directions: a can's axial slide (rim, top) is seen weakly, its spin not at all
coast_window: 25                 # unobservable: lost frames coast on the mean motion of this many poses
coast_break_deg: 1.5             # a lost frame corrected by more than this outside the blind direction ends the coasting
splat:
  mode: icp                     # icp | auto (when geometric complexity < complexity_threshold) | gs
  complexity_threshold: 0.008    # mean local curvature λ1/(λ1+λ2+λ3) of the keyframe's depth
  stride_px: 2                   # one Gaussian per stride² masked pixels of each keyframe
  fit_iterations: 20             # Adam steps fitting a new keyframe's Gaussians to its own view
  neighbours: 1                  # earlier keyframes, nearest in orientation, rendered as the frozen model
  max_correction_deg: 3.0        # larger changes than these are rejected (flag gs_rejected)
  max_correction_m: 0.01
  render: ${render}               # torch | gsplat (top-level render=)
  pose:
    levels: [1]                  # image pyramid (downscale factors), coarse to fine
    iterations: [40]             # Adam steps per level at most (early stopping)
    lambda_colour: 1.0           # L1 of locally normalised grey images (shading-robust)
    lambda_depth: 50.0           # per metre, L1 of the expected depth Σ zαT / Σ αT
    lambda_alpha: 0.0            # silhouette (pulls a partial model toward covering the frame)
