# The offline spin graph off: the tracker's poses are final (gtr/pgo/spin.py, README "Spin graph").
defaults:
  - schema
  - _self_

enabled: false
