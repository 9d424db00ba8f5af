# The paper's shape extraction: fit 3DGS on all keyframes (final poses) -> render RGB-D from the 162
# vertices of an icosphere (subdivision 2) around the object -> TSDF fusion -> mesh.ply; gaussians.ply beside
# it; textured_mesh.obj + .mtl + .png (mesh.ply UV-atlased, the texture baked from the keyframes). Every key,
# its default and its meaning: gtr/recon/tsdf.py (TsdfConfig, at the top), gtr/recon/gaussian_mesh.py
# (GaussianReconConfig, under gaussians), gtr/recon/texture.py (TextureConfig, under texture).
defaults:
  - gs_tsdf_schema
  - _self_

gaussians:
  render: ${render}
