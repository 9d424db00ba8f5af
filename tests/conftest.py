"""Shared fixtures: small seeded synthetic sequences and the real data beside the project."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from gtr.synth.generate import SynthSpec, generate_sequence

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def small_sequence(tmp_path_factory) -> Path:
    """A 6-frame 320x240 noise-free box sequence (read-only: copy it before changing it)."""
    out = tmp_path_factory.mktemp("seq") / "box"
    return generate_sequence(SynthSpec(object="box", frames=6, width=320, height=240), out, progress=False)


@pytest.fixture
def sequence_copy(small_sequence, tmp_path) -> Path:
    """A private copy of ``small_sequence`` that a test may break."""
    return Path(shutil.copytree(small_sequence, tmp_path / "seq"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real test data not found at {SHARED_DATA} (it sits beside the project in this setup)")
    return SHARED_DATA
