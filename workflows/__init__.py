"""Ray tasks and actors that compose ``gtr`` and ``storage``; the Hydra entry point (``gtr``)."""
