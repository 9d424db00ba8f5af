# Loop closure and sparse reprojection pose-graph optimisation over the keyframes, while tracking.
# Every key, its default and its meaning: gtr/pgo/loop.py (PGOConfig).
defaults:
  - schema
  - _self_

enabled: true
