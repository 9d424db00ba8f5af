"""Keyframe selection: the four reasons to take a keyframe and the two vetoes."""

import numpy as np
import pytest

from gtr.geometry import make_pose, rotation_about
from gtr.results import FLAG_LOST, FLAG_RELOCALISED
from gtr.tracking.config import TrackerConfig
from gtr.tracking.features import Keypoints
from gtr.tracking.keyframe_selection import select_keyframe
from gtr.tracking.state import TrackedFrame


def _frame(low_texture: bool = False, flags: int = 0, depth_pixels: int = 5000) -> TrackedFrame:
    h, w = 100, 100
    mask = np.zeros((h, w), bool)
    mask.flat[:depth_pixels] = True
    depth = np.where(mask, 0.5, 0.0)
    image = np.zeros((h, w), np.float32)
    return TrackedFrame(np.zeros((h, w, 3), np.uint8), depth, mask, image.astype(np.uint8), image, image, image,
                        Keypoints.empty(), 5.0, low_texture,
                        flags)


def _turned(deg: float) -> np.ndarray:
    return make_pose(rotation_about(np.array([0.0, 1.0, 0.0]), np.radians(deg)), np.array([0.0, 0.0, 0.5]))


@pytest.mark.parametrize("turn_deg, expected", [(9.9, False), (10.1, True)])
def test_rotation_from_the_last_keyframe_beyond_theta_kf_takes_a_keyframe(turn_deg, expected):
    config = TrackerConfig()
    assert config.keyframe_rotation_deg == 10.0
    assert select_keyframe(_frame(), _turned(turn_deg), _turned(0.0), 1.0, 0.0, config) is expected


def test_low_visibility_low_texture_lost_and_relocalised_frames_take_a_keyframe():
    config, still = TrackerConfig(), _turned(0.0)
    assert not select_keyframe(_frame(), still, still, 0.6, 0.0, config)
    assert select_keyframe(_frame(), still, still, 0.4, 0.0, config)          # visibility < 0.5
    assert select_keyframe(_frame(low_texture=True), still, still, 1.0, 0.0, config)
    assert select_keyframe(_frame(flags=FLAG_LOST), still, still, 1.0, 0.0, config)
    assert select_keyframe(_frame(flags=FLAG_RELOCALISED), still, still, 1.0, 0.0, config)


def test_too_little_depth_or_a_mostly_hidden_view_is_never_a_keyframe():
    config, still = TrackerConfig(max_hidden_share=0.5), _turned(0.0)
    assert select_keyframe(_frame(low_texture=True, depth_pixels=200), still, still, 1.0, 0.0, config)
    assert not select_keyframe(_frame(low_texture=True, depth_pixels=199), still, still, 1.0, 0.0, config)
    assert not select_keyframe(_frame(low_texture=True), still, still, 1.0, 0.6, config)
    assert select_keyframe(_frame(low_texture=True), still, still, 1.0, 0.4, config)
