"""gtr: Gaussian-splatting tracking and reconstruction of unknown objects (CPU first)."""

__version__ = "0.1.0"
