# Query-point tracking only (the TAP role): no dense matcher.
defaults:
  - schema
  - _self_

mode: points
