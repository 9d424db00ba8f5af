# Detector-free dense matching only (the LoFTR role).
defaults:
  - schema
  - _self_

mode: dense
