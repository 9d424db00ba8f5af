"""Shape reconstruction from posed RGB-D frames."""
