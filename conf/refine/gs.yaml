# refine=gs: refine=icp (conf/refine/icp.yaml, every other key) with 3DGS render-and-compare on every keyframe.
defaults:
  - icp
  - _self_

splat:
  mode: gs
