# Detector-free dense matching only (the LoFTR role).
defaults:
  - auto
  - _self_
mode: dense
