"""Short synthetic sequences for the tracker tests (seeded, cached per session)."""

from __future__ import annotations

import pytest

from gtr.io.sequence import open_sequence
from gtr.synth.generate import SynthSpec, generate_sequence
from gtr.synth.trajectory import TurntableTrajectory

SLOW_TURN = TurntableTrajectory(turn_deg=60.0, tilt_deg=20.0)  # ~5° per frame over 12 frames


@pytest.fixture(scope="session")
def box_sequence(tmp_path_factory):
    spec = SynthSpec(object="box", frames=16, width=320, height=240, trajectory=SLOW_TURN)
    return open_sequence(generate_sequence(spec, tmp_path_factory.mktemp("trk") / "box", progress=False))


@pytest.fixture(scope="session")
def bottle_sequence(tmp_path_factory):
    spec = SynthSpec(object="bottle", frames=16, width=320, height=240, trajectory=SLOW_TURN)
    return open_sequence(generate_sequence(spec, tmp_path_factory.mktemp("trk") / "bottle", progress=False))


@pytest.fixture(scope="session")
def can_turn_sequence(tmp_path_factory):
    """A full turn of the can then a 60° tilt: its print leaves the view for about half the turn."""
    spec = SynthSpec(object="can", frames=60, width=320, height=240,
                     trajectory=TurntableTrajectory(turn_deg=360.0, tilt_deg=60.0))
    return open_sequence(generate_sequence(spec, tmp_path_factory.mktemp("trk") / "can", progress=False))
