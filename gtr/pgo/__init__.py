"""Loop closure and sparse reprojection pose-graph optimisation over keyframes (README "Loop closure and pose-graph optimisation")."""
