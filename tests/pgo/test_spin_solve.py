"""The spin graph's solve on hand-made pair measurements (degrees; keyframe k at frame k)."""

from __future__ import annotations

import dataclasses

import numpy as np

from gtr.pgo.spin import SpinGraphConfig
from gtr.pgo.spin_solve import solve_corrections

N = 60


def _near_pairs(true: np.ndarray, first: int, last: int) -> list[tuple[int, int, float, float]]:
    """Exact pairs up to six keyframes apart among keyframes ``first``..``last``."""
    return [(i, j, float(true[j] - true[i]), 0.5) for i in range(first, last + 1)
            for j in range(i + 1, min(i + 7, last + 1))]


def test_far_pairs_across_a_stretch_no_near_pair_measures_set_its_turn():
    """The tracker coasted 3°/keyframe through a turn of 4°/keyframe (true correction δ_k = k); the print
    was in view only over keyframes 35–59, plus a lone near pair in the first stretch that read camera-fixed
    shading as "no spin", and four loop pairs 40 keyframes apart tie the first stretch to the second.
    Without the gate's widening over the unmeasured stretch (the near solution there is the prior's guess)
    three of the four loop pairs are refused and the first stretch keeps a 12.7° error (measured)."""
    true = np.arange(N, dtype=float)
    turned = 3.0 * np.arange(N)
    pure = [False] + [True] * (N - 1)
    pairs = _near_pairs(true, 35, N - 1) + [(8, 12, 0.0, 0.4)] + [(k, k + 40, 40.0, 0.4) for k in (0, 5, 10, 15)]
    found = solve_corrections(pairs, pure, list(range(N)), turned, SpinGraphConfig())
    assert len(found.far) == 4 and found.coverage == 1.0
    assert np.abs(found.delta - true).max() < 1.0
    narrow = solve_corrections(pairs, pure, list(range(N)), turned,
                               dataclasses.replace(SpinGraphConfig(), far_gate_per_gap_deg=0.0))
    assert len(narrow.far) == 1 and np.abs(narrow.delta - true).max() > 8.0


def test_a_lone_spin_step_inside_the_tilt_stays_tied_to_its_neighbours():
    """Keyframes 1–40 turn, 41–59 tilt, with one tilt step (keyframe 51) that looks like a pure spin: no
    constant-rate row reaches it, and before the fix nothing tied keyframes 51–59 to the rest (their
    corrections fell to about 0 from 38°)."""
    pure = [False] + [True] * 40 + [False] * 10 + [True] + [False] * 8
    turned = np.concatenate([3.0 * np.arange(41), 120.0 + 0.2 * np.arange(1, 20)])
    true = np.concatenate([np.arange(41.0), np.full(19, 40.0)])
    found = solve_corrections(_near_pairs(true, 0, 40), pure, list(range(N)), turned, SpinGraphConfig())
    assert abs(found.delta[40] - 40.0) < 0.5
    steps = np.abs(np.diff(found.delta[40:]))
    assert steps.max() < 0.5   # the tilt: no turn about the axis (the tracker's 0.2° steps undone)


def test_no_near_pair_gives_no_solution():
    pure = [False] + [True] * 9
    assert solve_corrections([(0, 9, 5.0, 0.5)], pure, list(range(10)), np.zeros(10), SpinGraphConfig()) is None
