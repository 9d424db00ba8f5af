# The paper's shape extraction: fit 3DGS on all keyframes (final poses) -> render RGB-D from the 162
# vertices of an icosphere (subdivision 2) around the object -> TSDF fusion -> mesh.ply; gaussians.ply beside it.
method: gs_tsdf
voxel_m: 0.002           # TSDF voxel (about 2 mm for 20 cm objects)
block_resolution: 16
block_count: 8000
depth_max_m: 3.0
trunc_voxels: 6.0
texture:                 # textured_mesh.obj + .mtl + .png: mesh.ply UV-atlased, texture baked from the keyframes
  size_px: 1024          # the texture's side (0 = no textured mesh)
  atlas_partitions: 4    # UVAtlas on this many mesh parts in parallel (1 = one part: slow, fewer seams)
  depth_tol_m: 0.01      # a keyframe colours a texel when its measured depth agrees within this
  min_cosine: 0.2        # ... and the surface faces it by at least this cosine
  cosine_power: 4.0      # blend weight of a keyframe = cosine ** this
  delight: true          # bake the albedo under a camera-fixed light fitted to the keyframes (false: as seen)
  light_samples: 4000    # texels the light is fitted on
  light_min_views: 6     # fewer keyframes than this: no light fitted, the texture is what was seen
gaussians:
  stride_px: 4           # one Gaussian per stride² masked pixels of every keyframe
  depth_median_px: 5     # keyframe depth median-filtered (0, 3 or 5 px) before initialising and fitting
  fit_iterations: 400    # Adam steps over all keyframes (one view per step)
  fit_downscale: 2       # keyframes fitted at half resolution
  subdivisions: 2        # icosphere subdivision: 162 views
  view_px: 256           # virtual view size (square)
  fov_deg: 40.0
  margin: 1.15
  min_alpha: 0.5         # rendered pixels with less coverage are not fused
  max_view_gap_deg: 30.0 # skip views farther than this from every keyframe direction (partial scans)
  one_sided: true        # draw each Gaussian only from the side its keyframes saw (normals from keyframe depth)
  visible_tol_m: 0.01    # a keyframe sees a Gaussian when its depth there agrees this well
  facing_cos: 0.2        # one-sided: drawn where cos(normal, direction to the view) exceeds this
  render: ${render}
