"""OnlineTracker on short synthetic sequences: accuracy against GT, missing masks, tracking loss."""

from __future__ import annotations

import numpy as np
import pytest

from gtr.geometry import canonical_first_pose, geodesic_deg, invert_pose, is_rigid
from gtr.metrics.pose import evaluate_poses
from gtr.results import FLAG_COAST_STOPPED, FLAG_LOST, FLAG_MASK_PROPAGATED, FLAG_OCCLUDED
from gtr.tracking.tracker import OnlineTracker, TrackerConfig

MODEL_POINTS = np.random.default_rng(0).uniform(-0.08, 0.08, (500, 3))


def track(seq, config=None, drop_masks=False):
    tracker = OnlineTracker(seq.K, config or TrackerConfig())
    results = []
    for i in range(len(seq)):
        mask = None if drop_masks and i > 0 else seq.mask(i)
        results.append(tracker.step(seq.rgb(i), seq.depth_m(i), mask))
    return tracker, results


@pytest.mark.parametrize("mode", ["auto", "points", "dense"])
def test_box_accuracy_per_mode(box_sequence, mode):
    _, results = track(box_sequence, TrackerConfig(mode=mode))
    poses = np.stack([r.ob_in_cam for r in results])
    np.testing.assert_allclose(poses[0], canonical_first_pose(box_sequence.depth_m(0), box_sequence.K,
                                                              box_sequence.mask(0)))
    metrics = evaluate_poses(poses, box_sequence.gt_poses(), MODEL_POINTS)
    # Dense-only matching is the weaker ablation (measured 1.3° / 5.3 mm here); points and auto ~0.1°.
    r_bound, t_bound = (0.5, 2.0) if mode != "dense" else (2.5, 8.0)
    assert metrics.R_err_deg < r_bound and metrics.T_err_mm < t_bound, (mode, metrics)
    assert results[0].keyframe and sum(r.keyframe for r in results) >= 3
    assert all(np.isfinite(r.appearance_complexity) for r in results)
    assert all(np.isfinite(r.geometric_complexity) for r in results if r.keyframe)


def test_bottle_spin_comes_from_its_print(bottle_sequence):
    _, results = track(bottle_sequence)
    metrics = evaluate_poses(np.stack([r.ob_in_cam for r in results]), bottle_sequence.gt_poses(), MODEL_POINTS)
    assert metrics.R_err_deg < 1.0, metrics


def test_first_mask_only(box_sequence):
    _, results = track(box_sequence, drop_masks=True)
    assert all(r.flags & FLAG_MASK_PROPAGATED for r in results[1:])
    metrics = evaluate_poses(np.stack([r.ob_in_cam for r in results]), box_sequence.gt_poses(), MODEL_POINTS)
    assert metrics.R_err_deg < 1.0 and metrics.T_err_mm < 3.0, metrics
    iou = [(r.mask & box_sequence.mask(i)).sum() / (r.mask | box_sequence.mask(i)).sum() for i, r in enumerate(results)]
    assert min(iou) > 0.85


def test_a_broken_frame_is_flagged_and_stays_rigid(box_sequence):
    """No depth inside the mask: nothing of the object to track, so the frame is absent (pose held);
    black colour with depth is lost (the prediction, refined by the geometry)."""
    from gtr.results import FLAG_ABSENT

    seq = box_sequence
    tracker = OnlineTracker(seq.K)
    for i in range(4):
        last = tracker.step(seq.rgb(i), seq.depth_m(i), seq.mask(i))
    blank = tracker.step(np.zeros_like(seq.rgb(4)), np.zeros_like(seq.depth_m(4)), seq.mask(4))
    assert blank.flags & FLAG_ABSENT and not blank.flags & FLAG_LOST
    np.testing.assert_array_equal(blank.ob_in_cam, last.ob_in_cam)
    dark = tracker.step(np.zeros_like(seq.rgb(4)), seq.depth_m(4), seq.mask(4))
    assert dark.flags & FLAG_LOST and is_rigid(dark.ob_in_cam, atol=1e-6)
    after = tracker.step(seq.rgb(5), seq.depth_m(5), seq.mask(5))
    assert np.all(np.isfinite(after.ob_in_cam)) and is_rigid(after.ob_in_cam, atol=1e-6)


def test_bad_config_and_first_frame():
    with pytest.raises(ValueError, match="tracker mode"):
        TrackerConfig(mode="magic")
    with pytest.raises(ValueError, match="first frame needs a non-empty mask"):
        OnlineTracker(np.eye(3)).step(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.float32), None)


def test_refine_gs_runs_render_and_compare_on_keyframes(box_sequence):
    from gtr.results import FLAG_GS_REFINED, FLAG_GS_REJECTED
    from gtr.splat.keyframes import SplatRefineConfig
    tracker, results = track(box_sequence, TrackerConfig(splat=SplatRefineConfig(mode="gs")))
    keyframes = [r for r in results if r.keyframe]
    assert len(tracker.splats) == len(keyframes)
    assert all(r.flags & (FLAG_GS_REFINED | FLAG_GS_REJECTED) for r in keyframes[1:])
    assert all("gs_refine" in r.timings_ms for r in keyframes[1:])
    metrics = evaluate_poses(np.stack([r.ob_in_cam for r in results]), box_sequence.gt_poses(), MODEL_POINTS)
    # Measured 2026-12-13: gs refinement is less precise than the ICP + photometric refinement it follows.
    assert metrics.R_err_deg < 1.5 and metrics.T_err_mm < 3.0, metrics


def test_refine_auto_only_touches_smooth_keyframes():
    from gtr.splat.keyframes import SplatRefineConfig
    auto = SplatRefineConfig(mode="auto", complexity_threshold=0.008)
    assert auto.applies(0.005) and not auto.applies(0.02) and not auto.applies(float("nan"))
    assert SplatRefineConfig(mode="gs").applies(0.5) and not SplatRefineConfig(mode="icp").applies(0.0)
    with pytest.raises(ValueError, match="refine mode"):
        SplatRefineConfig(mode="always")


def test_lost_frames_coast_on_the_spin_and_follow_the_geometry(can_turn_sequence):
    """While the can's print is out of view every frame is lost. lost_anchor = unobservable lets the
    geometry correct the tilt and shift and coasts the spin on the tracked frames' velocity; holding
    the whole prediction (all) lets the tilt phase run away."""
    seq = can_turn_sequence
    errors = {}
    for anchor in ("all", "unobservable"):
        tracker = OnlineTracker(seq.K, TrackerConfig(lost_anchor=anchor))
        results = [tracker.step(seq.rgb(i), seq.depth_m(i), seq.mask(i)) for i in range(len(seq))]
        assert sum(bool(r.flags & FLAG_LOST) for r in results) > 20  # the blind half of the turn
        errors[anchor] = evaluate_poses(np.stack([r.ob_in_cam for r in results]), seq.gt_poses(),
                                        MODEL_POINTS).R_err_deg
    assert errors["unobservable"] < 7.0, errors   # measured 5.2
    assert errors["all"] > 12.0, errors           # measured 17.5
    with pytest.raises(ValueError, match="lost_anchor"):
        TrackerConfig(lost_anchor="some")


def test_a_restored_stopped_coast_predicts_no_rotation_and_the_recent_shift():
    """Resuming inside a lost streak whose coasting stopped (``coast_stopped``): the blind rotation holds
    (zero) and the centre keeps the recent displacement; without the flag, the streak coasts on the
    velocity of the poses before it."""
    from gtr.geometry import make_pose, rotation_about

    config = TrackerConfig(coast_break_deg=1.5)
    poses = [make_pose(rotation_about([0, 1, 0], np.radians(4.0 * i)), np.array([0.001 * i, 0.0, 0.5]))
             for i in range(30)]
    stopped = OnlineTracker(np.diag([500.0, 500.0, 1.0]), config)
    stopped.restore([], poses, lost_streak=3, coast_stopped=True)
    prediction = stopped.predict()
    assert geodesic_deg(prediction[:3, :3], poses[-1][:3, :3]) < 1e-9
    np.testing.assert_allclose(prediction[:3, 3], poses[-1][:3, 3] + [0.001, 0, 0], atol=1e-9)
    coasting = OnlineTracker(np.diag([500.0, 500.0, 1.0]), config)
    coasting.restore([], poses, lost_streak=3)
    assert abs(geodesic_deg(coasting.predict()[:3, :3], poses[-1][:3, :3]) - 4.0) < 1e-6


def test_a_scanned_lost_frame_resets_the_coasting_rate_and_a_restore_agrees():
    """Frame 1 under-turned (1° of a true 4°/frame) and set the coasting rate of the lost streak after it;
    a lost frame whose spin scan answered (``spin_scanned``) at the true angle re-sets the rate from the
    window up to it (``coast_rate_from_scans``) — 4°/frame, where the old rate predicts 1° — and a
    restore inside the streak, told where that frame lies, predicts the same pose."""
    from types import SimpleNamespace

    from gtr.geometry import make_pose, rotation_about
    from gtr.results import FLAG_SPIN_SCANNED

    K = np.diag([500.0, 500.0, 1.0])

    def pose(deg):
        return make_pose(rotation_about([0, 1, 0], np.radians(deg)), np.array([0.0, 0.0, 0.5]))

    def frame(flags):
        return SimpleNamespace(flags=flags, blind_axis=np.array([0.0, 1.0, 0.0]), depth_m=None, mask=None)

    angles = [0.0, 1.0, 2.0, 3.0, 4.0, 20.0, 24.0]   # frames 2-6 lost, frame 5 scanned (20° = 5 x 4°)
    for from_scans, expected in ((True, 4.0), (False, 1.0)):
        tracker = OnlineTracker(K, TrackerConfig(coast_rate_from_scans=from_scans))
        tracker.history = [pose(0.0), pose(1.0)]
        for i, angle in enumerate(angles[2:], start=2):
            predicted = tracker.predict()
            tracker._update_motion(frame(FLAG_LOST | (FLAG_SPIN_SCANNED if i == 5 else 0)), pose(angle), predicted,
                                   False)
        step = geodesic_deg(tracker.predict()[:3, :3], pose(angles[-1])[:3, :3])
        assert abs(step - expected) < 1e-6, (from_scans, step)
        restored = OnlineTracker(K, TrackerConfig(coast_rate_from_scans=from_scans))
        restored.restore([], [pose(a) for a in angles], lost_streak=5, scanned_in_streak=1)
        np.testing.assert_allclose(restored.predict(), tracker.predict(), atol=1e-12)


def test_a_correction_on_a_mostly_hidden_lost_frame_does_not_stop_the_coasting():
    """A lost frame whose geometric correction tilts it 3° off the prediction stops the blind coasting (the
    motion changed), unless the frame is flagged occluded (an occluder hides more than ``occluded_share`` of
    it) and ``coast_break_occluded`` is off: then the sliver left in view is no evidence, and the spin coasts
    on at the 4°/frame of the frames before."""
    from types import SimpleNamespace

    from gtr.geometry import make_pose, rotation_about

    K = np.diag([500.0, 500.0, 1.0])
    spin = [make_pose(rotation_about([0, 1, 0], np.radians(4.0 * i)), np.array([0.0, 0.0, 0.5])) for i in range(10)]
    for occluded, judged, coasts in ((True, False, True), (False, False, False), (True, True, False)):
        tracker = OnlineTracker(K, TrackerConfig(coast_break_deg=1.5, coast_break_occluded=judged))
        tracker.history = list(spin)
        for _ in range(2):  # two lost frames: the first starts the coasting, the second is corrected
            predicted = tracker.predict()
            tilted = make_pose(rotation_about([1, 0, 0], np.radians(3.0)), np.zeros(3)) @ predicted
            frame = SimpleNamespace(flags=FLAG_LOST | (FLAG_OCCLUDED if occluded else 0),
                                    blind_axis=np.array([0.0, 1.0, 0.0]), depth_m=None, mask=None)
            tracker._update_motion(frame, tilted if tracker._coasting is not None else predicted, predicted, False)
        step = geodesic_deg(tracker.predict()[:3, :3], tracker.history[-1][:3, :3])
        assert (abs(step - 4.0) < 1e-3) if coasts else (step < 1e-3), (occluded, judged, step)
        assert bool(frame.flags & FLAG_COAST_STOPPED) != coasts


def test_confidence_is_high_on_a_tracked_box(box_sequence):
    _, results = track(box_sequence)
    confidence = np.array([r.confidence for r in results])
    assert results[0].confidence == 1.0
    assert np.all((confidence >= 0) & (confidence <= 1)) and np.median(confidence) > 0.8, confidence


def test_geometry_overrules_a_lost_pose_that_the_model_contradicts(box_sequence):
    """A lost frame whose pose jumped 40° (a false re-localisation: ICP started there does not come back)
    while ICP from a good prediction fits: the ICP pose wins; a pose the geometry cannot tell from ICP's stays."""
    from gtr.geometry import make_pose, rotation_about
    from gtr.results import FLAG_GEOMETRY_OVERRULED

    seq = box_sequence
    tracker = OnlineTracker(seq.K, TrackerConfig(verify_geometry=True))
    for i in range(6):
        tracker.step(seq.rgb(i), seq.depth_m(i), seq.mask(i))
    truth = seq.gt_pose(6) @ invert_pose(seq.gt_pose(0)) @ tracker.history[0]
    frame = tracker._prepare(seq.rgb(6), seq.depth_m(6), seq.mask(6), FLAG_LOST)
    wrong = make_pose(rotation_about([0, 1, 0], np.radians(40.0)), np.zeros(3)) @ truth
    wrong[:3, 3] = truth[:3, 3]
    verified = tracker._verify_geometry(frame, wrong, truth)
    assert frame.flags & FLAG_GEOMETRY_OVERRULED
    assert geodesic_deg(verified[:3, :3], truth[:3, :3]) < 1.0
    frame = tracker._prepare(seq.rgb(6), seq.depth_m(6), seq.mask(6), FLAG_LOST)
    kept = tracker._verify_geometry(frame, truth, truth)
    assert not frame.flags & FLAG_GEOMETRY_OVERRULED and np.allclose(kept, truth)


def test_refinement_from_a_far_start_associates_again_until_it_settles(box_sequence):
    """A coarse pose 7° off about the optical axis (a dense registration misled by a hand's edge) on a box
    half hidden (its mask's left half cut) and a short solver (2 steps per round): the two association
    rounds leave degrees of error, the repeated rounds (``refine_repeat_rounds``) reach the truth on a
    dense-matched frame; a frame the query points tracked keeps the fixed rounds."""
    from dataclasses import replace

    from gtr.geometry import make_pose, rotation_about
    from gtr.results import FLAG_DENSE

    seq = box_sequence
    tracker = OnlineTracker(seq.K, TrackerConfig())
    for i in range(6):
        tracker.step(seq.rgb(i), seq.depth_m(i), seq.mask(i))
    truth = seq.gt_pose(6) @ invert_pose(seq.gt_pose(0)) @ tracker.history[0]
    start = make_pose(rotation_about([0.0, 0.0, 1.0], np.radians(7.0)), np.zeros(3)) @ truth
    start[:3, 3] = truth[:3, 3] + [0.004, 0.0, 0.0]
    half = seq.mask(6).copy()
    columns = np.flatnonzero(half.any(axis=0))
    half[:, : columns[0] + len(columns) // 2] = False
    errors = {}
    for repeats, flags in ((0, FLAG_DENSE), (4, FLAG_DENSE), (4, 0)):
        tracker.config = replace(TrackerConfig(), refine_repeat_rounds=repeats, refine_iterations=2)
        frame = tracker._prepare(seq.rgb(6), seq.depth_m(6), half, flags)
        errors[repeats, flags] = geodesic_deg(tracker._refine(frame, start)[:3, :3], truth[:3, :3])
    assert errors[0, FLAG_DENSE] > 1.5 and errors[4, FLAG_DENSE] < 0.3, errors
    assert errors[4, 0] == pytest.approx(errors[0, FLAG_DENSE], abs=1e-9)  # tracked points: the fixed rounds


def test_a_pose_whose_refinement_was_rejected_or_that_jumped_is_checked_against_the_geometry(box_sequence):
    """A 40° jump (ICP started there does not come back) that the refinement rejected stays without
    ``verify_rejected`` and is overruled by ICP from the prediction with it; ``verify_jump_deg`` catches
    the same jump by its size."""
    from dataclasses import replace

    from gtr.geometry import make_pose, rotation_about
    from gtr.results import FLAG_GEOMETRY_OVERRULED, FLAG_ICP_REJECTED

    seq = box_sequence
    tracker = OnlineTracker(seq.K, TrackerConfig(silhouette_margin=0.0))
    for i in range(6):
        tracker.step(seq.rgb(i), seq.depth_m(i), seq.mask(i))
    truth = seq.gt_pose(6) @ invert_pose(seq.gt_pose(0)) @ tracker.history[0]
    wrong = make_pose(rotation_about([0, 1, 0], np.radians(40.0)), np.zeros(3)) @ truth
    wrong[:3, 3] = truth[:3, 3]
    for settings, flags, overruled in ((dict(verify_rejected=False), FLAG_ICP_REJECTED, False),
                                       (dict(verify_rejected=True), FLAG_ICP_REJECTED, True),
                                       (dict(verify_jump_deg=5.0), 0, True),
                                       (dict(verify_jump_deg=50.0), 0, False)):
        tracker.config = replace(TrackerConfig(silhouette_margin=0.0), **settings)
        frame = tracker._prepare(seq.rgb(6), seq.depth_m(6), seq.mask(6), flags)
        verified = tracker._verified(frame, wrong, truth)
        assert bool(frame.flags & FLAG_GEOMETRY_OVERRULED) == overruled, settings
        assert geodesic_deg(verified[:3, :3], truth[:3, :3]) < (1.0 if overruled else 100.0)
        if not overruled:
            assert np.allclose(verified, wrong)


def test_the_image_term_is_dropped_where_the_keyframe_geometry_is_complex(box_sequence):
    """``image_term_max_complexity``: on a textured frame whose photometric keyframe's geometric complexity
    lies above the bar, while the last refinement's geometry saw every rotation, the refinement is the
    geometry-only one (the keyframe without photometric samples); below the bar, or after a refinement
    blind to a rotation (a symmetric object's spin), the image term stays and moves the pose."""
    from dataclasses import replace

    from gtr.geometry import make_pose, rotation_about

    seq = box_sequence
    tracker = OnlineTracker(seq.K, TrackerConfig())
    for i in range(6):
        tracker.step(seq.rgb(i), seq.depth_m(i), seq.mask(i))
    keyframe = tracker.keyframes[-1]
    assert not keyframe.low_texture and 0.0 < keyframe.geometric_complexity < 0.05
    truth = seq.gt_pose(6) @ invert_pose(seq.gt_pose(0)) @ tracker.history[0]
    start = make_pose(rotation_about([0.0, 1.0, 0.0], np.radians(1.5)), np.zeros(3)) @ truth

    def refined(bar: float, photometric: bool = True, blind: bool = False) -> np.ndarray:
        tracker.config = replace(TrackerConfig(), image_term_max_complexity=bar)
        tracker._spin_blind = blind
        saved, keyframe.photometric = keyframe.photometric, keyframe.photometric if photometric else None
        frame = tracker._prepare(seq.rgb(6), seq.depth_m(6), seq.mask(6), 0)
        assert not frame.low_texture
        try:
            return tracker._refine(frame, start)
        finally:
            keyframe.photometric = saved

    geometry_only = refined(0.0, photometric=False)
    gated = refined(keyframe.geometric_complexity * 0.5)
    kept = refined(keyframe.geometric_complexity * 2.0)
    blind = refined(keyframe.geometric_complexity * 0.5, blind=True)
    off = refined(0.0)
    np.testing.assert_allclose(gated, geometry_only, atol=1e-12)
    np.testing.assert_allclose(kept, off, atol=1e-12)
    np.testing.assert_allclose(blind, off, atol=1e-12)
    assert not np.allclose(off, geometry_only, atol=1e-6)  # the image term did move it
    assert geodesic_deg(gated[:3, :3], truth[:3, :3]) < 0.5 and geodesic_deg(kept[:3, :3], truth[:3, :3]) < 0.5
