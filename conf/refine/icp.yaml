# Keyframe refinement: point-to-plane ICP on the fused keyframe model, fused by information with the
# texture correspondences (no 3DGS render-and-compare yet: that is refine=gs/auto, a later issue).
refine_all_frames: true          # the paper refines keyframes only; false reproduces that
voxel_m: 0.003
icp_distances_m: [0.01, 0.004]
icp_min_fitness: 0.3
icp_max_correction_deg: 8.0
icp_max_correction_m: 0.02
texture_sigma_factor: 2.0
texture_min_sigma_m: 0.0005
