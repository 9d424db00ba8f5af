# Loop closure and pose-graph optimisation off (the tracker's poses are final).
defaults:
  - schema
  - _self_

enabled: false
