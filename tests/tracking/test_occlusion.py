"""Object / occluder masks without a given mask, against the generator's true visible-object and hand masks."""

from __future__ import annotations

import numpy as np
import pytest

from gtr.geometry import backproject, invert_pose, make_pose, rotation_about
from gtr.io.sequence import open_sequence
from gtr.synth.generate import SynthSpec, generate_sequence
from gtr.synth.trajectory import TurntableTrajectory
from gtr.tracking.object_model import ObjectModel, frame_cloud
from gtr.tracking.occlusion import find_support_plane, propagate_masks

VOXEL = 0.003


@pytest.fixture(scope="module")
def hand_box(tmp_path_factory):
    """A randomised box on a table with a hand sweeping in front of it (masks exclude the hand)."""
    spec = SynthSpec(object="box", frames=24, width=320, height=240, seed=1000, variety="random", occluder="hand",
                     trajectory=TurntableTrajectory(turn_deg=60.0, tilt_deg=20.0))  # ~3° per frame, as at 30 Hz
    root = generate_sequence(spec, tmp_path_factory.mktemp("hand") / "box", progress=False)
    return open_sequence(root)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def test_support_plane_is_the_turntable(hand_box):
    seq = hand_box
    plane = find_support_plane(seq.depth_m(0), seq.K, seq.mask(0))
    assert plane is not None
    gt = seq.gt_poses()
    turn = gt[3][:3, :3] @ gt[0][:3, :3].T  # the turntable turns about its up axis (camera frame)
    angle = np.arccos(np.clip((np.trace(turn) - 1) / 2, -1, 1))
    axis = np.array([turn[2, 1] - turn[1, 2], turn[0, 2] - turn[2, 0], turn[1, 0] - turn[0, 1]]) / (2 * np.sin(angle))
    assert abs(plane[:3] @ axis) > 0.99, (plane, axis)
    # The object stands above it: the box's lowest points are within a few centimetres.
    v, u = np.nonzero(seq.mask(0))
    z = seq.depth_m(0)[v, u]
    points = np.stack([(u - seq.K[0, 2]) * z / seq.K[0, 0], (v - seq.K[1, 2]) * z / seq.K[1, 1], z], axis=1)
    side = points @ plane[:3] + plane[3]
    side = side if np.median(side) > 0 else -side
    assert side.min() > -0.005 and side.min() < 0.03


def _table_lowered(seq, plane: np.ndarray, drop_m: float) -> np.ndarray:
    """Frame 0's depth with the table (pixels within 5 mm of ``plane``, off the mask) ``drop_m`` farther
    from the object along its normal: the object then floats that much higher above it."""
    depth = seq.depth_m(0).astype(np.float64)
    off_mask = (depth > 0) & ~seq.mask(0)
    v, u = np.nonzero(off_mask)                 # backproject walks the pixels in the same (row-major) order
    on_table = np.abs(backproject(depth, seq.K, off_mask) @ plane[:3] + plane[3]) < 0.005
    assert on_table.sum() > 1000
    object_side = np.sign(np.median(backproject(depth, seq.K, seq.mask(0)) @ plane[:3] + plane[3]))
    lowered = plane[3] + object_side * drop_m   # n·x + d' = 0, drop_m farther from the object
    v, u = v[on_table], u[on_table]
    rays = np.stack([(u - seq.K[0, 2]) / seq.K[0, 0], (v - seq.K[1, 2]) / seq.K[1, 1], np.ones(len(u))], axis=1)
    depth[v, u] = -lowered / (rays @ plane[:3])
    return depth.astype(np.float32)


def test_support_plane_found_under_an_object_held_above_it_and_the_tracker_uses_its_config(hand_box):
    """An object 5 cm higher above its table than the generator's (dev box s1006 floats 42 mm above it at
    frame 0) still gets the plane at the default ``support_gap_m``, not at the old 30 mm; the tracker's own
    ``propagation`` settings decide it (it used the defaults whatever the config said)."""
    from gtr.tracking.config import TrackerConfig
    from gtr.tracking.occlusion import PropagationConfig
    from gtr.tracking.tracker import OnlineTracker

    seq = hand_box
    plane = find_support_plane(seq.depth_m(0), seq.K, seq.mask(0))
    depth = _table_lowered(seq, plane, 0.05)
    lowered = find_support_plane(depth, seq.K, seq.mask(0))
    assert lowered is not None and abs(lowered[:3] @ plane[:3]) > 0.999
    assert find_support_plane(depth, seq.K, seq.mask(0), PropagationConfig(support_gap_m=0.03)) is None
    for gap, found in ((0.03, False), (0.1, True)):
        tracker = OnlineTracker(seq.K, TrackerConfig(propagation=PropagationConfig(support_gap_m=gap)))
        tracker.step(seq.rgb(0), depth, seq.mask(0), index=0)
        assert (tracker.support_plane is not None) is found, gap


def test_propagated_mask_leaves_out_the_hand_and_the_table(hand_box):
    seq = hand_box
    plane = find_support_plane(seq.depth_m(0), seq.K, seq.mask(0))
    model = ObjectModel(VOXEL)
    model.add(frame_cloud(seq.depth_m(0), seq.K, seq.mask(0), VOXEL), seq.gt_pose(0))
    checked, ious = 0, []
    for i in range(1, len(seq)):
        truth, hand = seq.mask(i), seq.occluder(i)
        predicted = make_pose(rotation_about([0, 1, 0], np.radians(1.0)), np.array([0.002, 0, 0])) @ seq.gt_pose(i)
        masks = propagate_masks(seq.depth_m(i), seq.K, model.points, predicted, VOXEL, support_plane=plane)
        assert _iou(masks.object, truth) > 0.8, (i, _iou(masks.object, truth))
        assert np.count_nonzero(masks.object & ~truth) <= 0.02 * np.count_nonzero(truth), i  # no table, no hand
        assert np.count_nonzero(masks.object & hand) <= 0.005 * np.count_nonzero(masks.object), i
        ious.append(_iou(masks.object, truth))
        in_front = hand & masks.expected
        if np.count_nonzero(in_front) > 200:  # the hand crosses the object: it is found there
            assert np.count_nonzero(masks.occluder & in_front) > 0.9 * np.count_nonzero(in_front), i
            assert np.count_nonzero(masks.occluder & truth) <= 0.01 * np.count_nonzero(masks.occluder), i
            assert abs(masks.hidden_share - np.count_nonzero(in_front) / np.count_nonzero(masks.expected)) < 0.1
            checked += 1
        model.add(frame_cloud(seq.depth_m(i), seq.K, truth, VOXEL), seq.gt_pose(i))
    assert checked >= 3, checked
    assert np.median(ious) > 0.97, np.median(ious)


def test_a_given_occluder_is_added_and_never_object(hand_box):
    seq = hand_box
    model = ObjectModel(VOXEL)
    model.add(frame_cloud(seq.depth_m(0), seq.K, seq.mask(0), VOXEL), seq.gt_pose(0))
    i = int(np.argmax([np.count_nonzero(seq.occluder(k) & seq.mask(k - 1)) for k in range(1, 6)])) + 1
    given = np.zeros_like(seq.mask(i))
    given[:, : given.shape[1] // 2] = True  # an (over-wide) given occluder: the left half of the image
    masks = propagate_masks(seq.depth_m(i), seq.K, model.points, seq.gt_pose(i), VOXEL, occluder_given=given)
    assert masks.occluder[given].all() and not (masks.object & given).any()


def test_nothing_to_render_gives_empty_masks(hand_box):
    seq = hand_box
    behind = make_pose(np.eye(3), np.array([0.0, 0.0, -1.0]))  # the model behind the camera
    masks = propagate_masks(seq.depth_m(1), seq.K, np.zeros((10, 3)), behind @ invert_pose(np.eye(4)), VOXEL)
    assert not masks.object.any() and not masks.expected.any() and masks.hidden_share == 0.0
