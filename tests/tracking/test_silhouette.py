"""Silhouette consistency: the model at the true pose stays in its mask; a slide the geometry cannot see
leaves it; an occluder in front is allowed."""

from __future__ import annotations

import numpy as np

from gtr.geometry import backproject
from gtr.results import FLAG_SPIN_BLIND
from gtr.tracking.silhouette import allowed_region, outside_share
from gtr.tracking.tracker import OnlineTracker, TrackerConfig

K = np.array([[300.0, 0, 80], [0, 300.0, 60], [0, 0, 1]])


def _face_on_plate() -> tuple[np.ndarray, np.ndarray]:
    """A flat plate 0.5 m in front of the camera, seen face-on: its mask and its points (camera = object frame)."""
    mask = np.zeros((120, 160), bool)
    mask[30:90, 40:120] = True
    depth = np.where(mask, 0.5, 0.0)
    return mask, backproject(depth, K, mask)


def test_a_slide_along_the_face_leaves_the_mask_and_an_occluder_is_allowed():
    mask, points = _face_on_plate()
    allowed = allowed_region(mask, None, 2)
    assert outside_share(points, np.eye(4), K, allowed) == 0.0
    slide = np.eye(4)
    slide[0, 3] = 0.5 * 10 / 300.0  # 10 px to the right: point-to-plane ICP on the plate cannot see it
    share = outside_share(points, slide, K, allowed)
    assert 0.08 < share < 0.14  # (10 - 2 px tolerance) of the plate's 80 px width
    hand = np.zeros_like(mask)
    hand[:, 115:] = True  # something in front of the object's right part: the model may project behind it
    assert outside_share(points, slide, K, allowed_region(mask, hand, 2)) == 0.0
    assert outside_share(points, np.eye(4), K, allowed_region(np.zeros_like(mask), None, 2)) == 1.0


def test_the_geometry_is_spin_blind_on_a_bottle_and_not_on_a_box(box_sequence, bottle_sequence):
    shares = {}
    for name, seq in (("box", box_sequence), ("bottle", bottle_sequence)):
        tracker = OnlineTracker(seq.K, TrackerConfig())
        flags = [tracker.step(seq.rgb(i), seq.depth_m(i), seq.mask(i)).flags for i in range(len(seq))]
        shares[name] = np.mean([bool(f & FLAG_SPIN_BLIND) for f in flags[1:]])
    assert shares["bottle"] == 1.0 and shares["box"] < 0.3, shares
