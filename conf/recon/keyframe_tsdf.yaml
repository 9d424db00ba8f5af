# The cheaper mesh: TSDF fusion of the masked keyframes with their final poses (open3d VoxelBlockGrid), and
# the textured mesh. Every key, its default and its meaning: gtr/recon/tsdf.py (TsdfConfig, at the top),
# gtr/recon/texture.py (TextureConfig, under texture).
defaults:
  - keyframe_tsdf_schema
  - _self_
