"""Online tracking: features, matching, robust registration, refinement, the OnlineTracker."""
