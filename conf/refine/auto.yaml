# refine=auto: refine=icp (conf/refine/icp.yaml, every other key) with 3DGS render-and-compare on keyframes of
# smooth geometry (geometric complexity < splat.complexity_threshold).
defaults:
  - icp
  - _self_

splat:
  mode: auto
