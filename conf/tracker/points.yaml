# Query-point tracking only (the TAP role): no dense matcher.
defaults:
  - auto
  - _self_
mode: points
