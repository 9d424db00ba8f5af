# Online tracker (gtr.tracking.tracker.TrackerConfig). auto = per-frame appearance-complexity switch
# between the query-point tracker (rich texture) and the dense matcher (low texture).
mode: auto
low_texture_threshold: 2.5      # SIFT keypoints per 1000 masked px
max_query_points: 400
keyframe_rotation_deg: 10.0     # θ_kf
min_visibility: 0.5             # v_min
noise_bound_m: 0.004            # TEASER inlier bound
min_inliers: 8
max_jump_deg: 25.0
max_jump_m: 0.05
high_pass_sigma_px: 3.0
normalise_sigma_px: 2.0
lk_window_px: 11
fb_threshold_px: 1.0
min_silhouette_px: 6.0
min_eigen_ratio: 0.15
min_motion_information: 0.1
min_view_cosine: 0.5
dense_step_px: 6
static_track_px: 1.0
min_motion_deg: 0.5
min_motion_m: 0.002
min_contradiction_deg: 1.5
complexity_radius_m: 0.01
relocalise_candidates: 4
velocity_window: 5
min_keyframe_pixels: 200
relocalise_max_deviation_deg: 15.0
occluder_track_clearance_px: 8  # with an occluder in view: matches this close to it are dropped (tracks end) ...
surprise_deg: 8.0               # ... and a registration this far from the predicted motion ...
surprise_min_inliers: 16        # ... needs this many inliers, else the frame has no answer
first_mask_only: false          # ignore the input's masks after frame 0 (propagate them all)
dense_min_motion_information: 0.1  # dense matches whose texture cannot see their predicted motion are dropped while the geometry sees every rotation (0 = off)
shadow_ratio: 0.75              # dense matches where the light changed by more than this ratio (colour kept) are dropped while the geometry sees every rotation (0 = off)
shadow_chroma_tol: 0.03
shadow_dilate_px: 8
occluded_share: 0.5             # an occluder hides more of the expected silhouette: flag occluded
max_hidden_share: 1.0           # ... more than this: no keyframe (1 = off; 0.5 measured worse on dev)
propagation:                    # masks of frames without one (gtr.tracking.occlusion.PropagationConfig)
  grow_px: 12                   # band around the model silhouette the object may move / grow into
  surface_tol_m: 0.05           # object: at most this far behind the farthest model surface around it
  occluder_margin_m: 0.015      # occluder: depth this much in front of the nearest model surface
  occluder_min_px: 30
  occluder_clearance_px: 0      # object pixels kept this far from the occluder (0: only off it)
  plane_tol_m: 0.005            # support plane (fitted around the first mask): never object
  plane_min_share: 0.2
  plane_ring_px: 30
  support_gap_m: 0.03
  edge_step_m: 0.01             # the occluder region does not grow across depth steps above this
  keep_component_share: 0.05    # object pieces this share of the largest are kept (a finger splits it)
