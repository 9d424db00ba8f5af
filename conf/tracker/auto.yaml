# Online tracker: every key, its default and its meaning is in gtr/tracking/config.py (TrackerConfig);
# `gtr input=SEQ --cfg job` prints the composed config. auto = per-frame appearance-complexity switch
# between the query-point tracker (rich texture) and the dense matcher (low texture).
defaults:
  - schema
  - _self_

mode: auto
