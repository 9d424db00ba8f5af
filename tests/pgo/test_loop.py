"""Loop-closure trigger, re-expression of frames after PGO, and a loop closing in the tracker."""

from __future__ import annotations

import numpy as np
import pytest

from gtr.geometry import geodesic_deg, make_pose, rotation_about
from gtr.io.sequence import open_sequence
from gtr.metrics.pose import align_first_frame
from gtr.pgo.loop import LoopDetector, PGOConfig, reexpress_poses
from gtr.synth.generate import SynthSpec, generate_sequence
from gtr.synth.trajectory import TurntableTrajectory
from gtr.tracking.tracker import OnlineTracker, TrackerConfig

Y = np.array([0.0, 1.0, 0.0])


def _pose(deg: float) -> np.ndarray:
    return make_pose(rotation_about(Y, np.deg2rad(deg)), np.array([0.0, 0.0, 0.5]))


def test_trigger_arms_past_half_a_turn_then_needs_visibility():
    loop = LoopDetector(PGOConfig(enabled=True), keyframe_rotation_deg=10.0)
    start = _pose(0)
    assert not loop.should_measure(start, _pose(120), 0.0)
    assert loop.should_measure(start, _pose(176), 0.0) and loop.armed
    assert not loop.triggers(start, _pose(120), 0.6)       # far: needs > 90 %
    assert loop.triggers(start, _pose(120), 0.95)
    assert loop.triggers(start, _pose(60), 0.6)            # near (< 90°): > 50 % is enough
    assert not loop.should_measure(start, _pose(60), 0.5)  # too many low-texture keyframes
    loop.closed(7)
    assert loop.canonical == 7 and not loop.armed and loop.closures == 1


def test_frames_keep_their_pose_relative_to_their_keyframe():
    poses = np.stack([_pose(d) for d in (0, 5, 10, 15, 20)])
    keyframe = np.array([True, False, True, False, False])
    fixed = _pose(12)
    out = reexpress_poses(poses, keyframe, {2: fixed})
    np.testing.assert_allclose(out[:2], poses[:2])
    np.testing.assert_allclose(out[2], fixed)
    for f in (3, 4):
        np.testing.assert_allclose(out[f] @ np.linalg.inv(out[2]), poses[f] @ np.linalg.inv(poses[2]), atol=1e-12)


def test_config_rejects_unknown_edge_sources():
    with pytest.raises(ValueError, match="closing_edge"):
        PGOConfig(closing_edge="magic")


@pytest.fixture(scope="module")
def full_turn(tmp_path_factory):
    spec = SynthSpec(object="box", frames=32, width=320, height=240,
                     trajectory=TurntableTrajectory(turn_deg=360.0, tilt_deg=0.0))
    return open_sequence(generate_sequence(spec, tmp_path_factory.mktemp("loop") / "box", progress=False))


def test_a_full_turn_closes_a_loop_and_stays_accurate(full_turn):
    seq = full_turn
    tracker = OnlineTracker(seq.K, TrackerConfig(pgo=PGOConfig(enabled=True)))
    poses, keyframes, closures = [], [], []
    for i in range(len(seq)):
        result = tracker.step(seq.rgb(i), seq.depth_m(i), seq.mask(i), index=i)
        poses.append(result.ob_in_cam)
        keyframes.append(result.keyframe)
        if result.corrected_keyframes:
            closures.append(i)
            poses = list(reexpress_poses(np.array(poses), np.array(keyframes), result.corrected_keyframes))
    assert closures and tracker.loop.closures >= 1
    aligned = align_first_frame(np.array(poses), seq.gt_poses())
    errors = [geodesic_deg(a[:3, :3], b[:3, :3]) for a, b in zip(aligned, seq.gt_poses())]
    turn = int(0.75 * len(seq))                  # the turntable phase (the rest is the tilt)
    assert np.mean(errors[:turn]) < 0.3 and errors[turn - 1] < 0.5, errors


def test_offline_replay_closes_the_loop_over_stored_keyframes(full_turn):
    seq = full_turn
    tracker = OnlineTracker(seq.K, TrackerConfig())          # pgo off: the chain's poses
    results = [tracker.step(seq.rgb(i), seq.depth_m(i), seq.mask(i), index=i) for i in range(len(seq))]
    poses = np.array([r.ob_in_cam for r in results])
    is_keyframe = np.array([r.keyframe for r in results])
    replay = OnlineTracker(seq.K, TrackerConfig(pgo=PGOConfig(offline=True)))
    corrected = replay.close_loops_offline([(i, seq.rgb(i), seq.depth_m(i), seq.mask(i), poses[i])
                                            for i in np.flatnonzero(is_keyframe)])
    assert replay.loop.closures == 1 and len(corrected) >= is_keyframe.sum() - 1
    assert set(corrected) <= set(np.flatnonzero(is_keyframe))

    def errors(p):
        aligned = align_first_frame(np.asarray(p), seq.gt_poses())
        return np.array([geodesic_deg(a[:3, :3], b[:3, :3]) for a, b in zip(aligned, seq.gt_poses())])

    before, after = errors(poses), errors(reexpress_poses(poses, is_keyframe, corrected))
    turn = int(0.75 * len(seq))
    # Measured: end of the turn 0.052° -> 0.030°, mean 0.057° -> 0.052°.
    assert after[turn - 1] < 0.8 * before[turn - 1], (before[turn - 1], after[turn - 1])
    assert after[:turn].mean() < 0.3
