# Refinement: ICP-style rounds on the fused keyframe model (associate, then a joint photometric (warped
# last keyframe, locally normalised) + point-to-plane Levenberg-Marquardt on the pose). Every key, its
# default and its meaning: gtr/tracking/config.py (TrackerConfig, the keys conf/schemas.py::REFINE_KEYS
# names) and gtr/splat/keyframes.py (SplatRefineConfig, under splat). refine=icp never runs 3DGS
# render-and-compare; refine=auto adds it on smooth keyframes; refine=gs on every keyframe.
defaults:
  - schema
  - _self_

splat:
  mode: icp
  render: ${render}               # torch | gsplat (top-level render=)
