# Loop closure and pose-graph optimisation off (the tracker's poses are final).
enabled: false
