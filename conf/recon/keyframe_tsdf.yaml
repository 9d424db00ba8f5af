# The cheaper mesh: TSDF fusion of the masked keyframes with their final poses (open3d VoxelBlockGrid).
method: keyframe_tsdf
voxel_m: 0.002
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
