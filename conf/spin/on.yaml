# The offline spin graph after tracking (README "Spin graph"): an axis-symmetric object's turn re-measured
# from every keyframe's unwrapped print. Every key, its default and its meaning: gtr/pgo/spin.py
# (SpinGraphConfig).
defaults:
  - schema
  - _self_

enabled: true
