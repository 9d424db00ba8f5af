# The cheaper mesh: TSDF fusion of the masked keyframes with their final poses (open3d VoxelBlockGrid).
method: keyframe_tsdf
voxel_m: 0.002
block_resolution: 16
block_count: 8000
depth_max_m: 3.0
trunc_voxels: 6.0
