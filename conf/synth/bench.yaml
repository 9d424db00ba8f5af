# The benchmark's sequences: the demo's settings (120 frames at 640x480, as in the issues' tables).
defaults:
  - demo
  - _self_
