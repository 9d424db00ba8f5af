# Loop closure after tracking, over the stored keyframe pool (the same trigger, closing refinement and
# pose graph as pgo=on, replayed on the stored keyframe poses; nothing is tracked again).
defaults:
  - schema
  - _self_

enabled: false
offline: true
