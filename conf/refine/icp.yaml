# Refinement: ICP-style rounds on the fused keyframe model (associate, then a joint photometric (warped
# last keyframe, locally normalised) + point-to-plane Levenberg-Marquardt on the pose)
# (no 3DGS render-and-compare yet: that is refine=gs/auto, a later issue).
refine_all_frames: true          # the paper refines keyframes only; false reproduces that
voxel_m: 0.003
icp_distances_m: [0.01, 0.004]
icp_min_fitness: 0.3
icp_max_correction_deg: 8.0
icp_max_correction_m: 0.02
photometric_points: 1500
photometric_blur_px: [3.0, 1.0]
refine_iterations: 5
geometric_sigma_m: 0.001
anchor_points: 5.0
anchor_points_lost: 1000.0
