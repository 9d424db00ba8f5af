# Loop closure (DESIGN §5) and sparse reprojection pose-graph optimisation over the keyframes.
enabled: true
offline: false                   # pgo=offline closes the loops after tracking instead (conf/pgo/offline.yaml)
visibility: 0.9                  # canonical frame's query points surviving in the current keyframe ...
visibility_near: 0.5             # ... or this many once the turn is back under near_deg
near_deg: 90.0
max_low_texture_fraction: 0.2    # skip when more keyframes than this are low-texture
kernel: cauchy                   # per-correspondence robust kernel: huber | cauchy | none
deltas_px: [32.0, 8.0, 2.0]      # graduated kernel thresholds, wide to narrow
iterations: 10                   # Levenberg-Marquardt iterations per threshold
max_matches_per_edge: 200
drift_deg_per_keyframe: 1.0      # loop-edge verification: allowed disagreement per keyframe apart
min_gate_deg: 3.0
