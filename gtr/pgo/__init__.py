"""Loop closure and sparse reprojection pose-graph optimisation over keyframes (DESIGN §5)."""
