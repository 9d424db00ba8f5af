"""The start of a symmetric object's turn: frame 1 has no motion prediction, so a textured frame whose
points give no answer is lost with frame 0's pose as its prediction. Only the spin scan sees the turn
there (``spin_scan_lost``); without it the first frames keep almost none of it and the lost streak after
them coasts on that rate (README "How the tracker works", session 22). And a textured frame of a glossy
symmetric object: its points set the spin, which the refinement's image term may turn back toward the
appearance fixed to the camera (``static_retry_spin_deg``, session 42; off by default)."""

from __future__ import annotations

import numpy as np
import pytest

from gtr.geometry import geodesic_deg, invert_pose
from gtr.io.sequence import open_sequence
from gtr.results import FLAG_LOST, FLAG_LOW_TEXTURE
from gtr.synth.generate import SynthSpec, generate_sequence
from gtr.synth.trajectory import TurntableTrajectory
from gtr.tracking.tracker import OnlineTracker, TrackerConfig

FRAMES = 5
RETRY_FRAMES = 16


@pytest.fixture(scope="module")
def sparse_can(tmp_path_factory):
    """Development seed 1004 of the randomised can (sparse marks), with sensor noise, 640x480, the
    benchmark's 120 frames (4°/frame); the first ``FRAMES`` are tracked."""
    spec = SynthSpec(object="can", frames=120, seed=1004, noise="real", variety="random", width=640, height=480,
                     trajectory=TurntableTrajectory(turn_deg=360.0, tilt_deg=110.0))
    return open_sequence(generate_sequence(spec, tmp_path_factory.mktemp("sparse_can"), progress=False))


def _track(seq, config, frames=FRAMES):
    tracker = OnlineTracker(seq.K, config)
    results = [tracker.step(seq.rgb(i), seq.depth_m(i), seq.mask(i), index=i) for i in range(frames)]
    gt = seq.gt_poses()
    errors = [geodesic_deg((r.ob_in_cam @ invert_pose(results[0].ob_in_cam))[:3, :3],
                           (gt[i] @ invert_pose(gt[0]))[:3, :3]) for i, r in enumerate(results)]
    return results, np.array(errors)


def test_textured_lost_frames_at_the_start_keep_the_turn(sparse_can):
    results, errors = _track(sparse_can, TrackerConfig())
    textured_lost = [i for i, r in enumerate(results) if r.flags & FLAG_LOST and not r.flags & FLAG_LOW_TEXTURE]
    assert 1 in textured_lost, [r.flags for r in results]   # the trap: frame 1 textured, no answer
    assert errors[1:4].max() < 1.5, errors                   # measured 0.38-0.66°
    _, without = _track(sparse_can, TrackerConfig(spin_scan_lost=0))
    assert without[3] > 8.0, without                          # measured 12.1°: frames 1-3 keep ~0.1°/frame


@pytest.fixture(scope="module")
def text_bottle(tmp_path_factory):
    """Development seed 1048 of the randomised bottle (a text print, glossy), noise-free, 640x480, the
    benchmark's 120 frames (4°/frame); the first ``RETRY_FRAMES`` are tracked."""
    spec = SynthSpec(object="bottle", frames=120, seed=1048, noise="none", variety="random", width=640,
                     height=480, trajectory=TurntableTrajectory(turn_deg=360.0, tilt_deg=110.0))
    return open_sequence(generate_sequence(spec, tmp_path_factory.mktemp("text_bottle"), progress=False))


def test_the_static_retry_keeps_the_image_term_from_turning_a_tracked_spin_back(text_bottle):
    results, errors = _track(text_bottle, TrackerConfig(static_retry_spin_deg=2.0), RETRY_FRAMES)
    assert sum(not r.flags & FLAG_LOW_TEXTURE for r in results) >= RETRY_FRAMES // 2   # mostly tracked points
    assert errors.max() < 2.5, errors                    # measured 0.2-1.1°
    _, without = _track(text_bottle, TrackerConfig(), RETRY_FRAMES)   # off, the default
    assert without[-1] > 15.0, without                   # measured 29.8°: 7-8° turned back every few frames
