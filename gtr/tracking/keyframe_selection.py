"""Keyframe selection: which frames join the keyframe pool (and are refined against the fused model).

A frame becomes a keyframe when its rotation from the last keyframe exceeds ``keyframe_rotation_deg``
(θ_kf), when fewer than ``min_visibility`` of the query points survived, when its texture is low (dense
matching drifts, so its reference is renewed every frame), or when it was lost or re-localised — unless
it has too little masked depth to learn from, or an occluder hides more than ``max_hidden_share`` of it.
"""

from __future__ import annotations

import numpy as np

from gtr.geometry import geodesic_deg
from gtr.results import FLAG_LOST, FLAG_RELOCALISED
from gtr.tracking.config import TrackerConfig
from gtr.tracking.state import TrackedFrame


def select_keyframe(frame: TrackedFrame, pose: np.ndarray, last_keyframe_pose: np.ndarray, visibility: float,
                    hidden_share: float, config: TrackerConfig) -> bool:
    """True when ``frame`` at ``pose`` (object-in-camera 4x4) should become a keyframe; ``visibility`` is
    the surviving share of the query points, ``hidden_share`` the share of the expected silhouette behind
    an occluder."""
    wanted = (frame.low_texture or visibility < config.min_visibility
              or geodesic_deg(pose[:3, :3], last_keyframe_pose[:3, :3]) > config.keyframe_rotation_deg
              or bool(frame.flags & (FLAG_LOST | FLAG_RELOCALISED)))
    if wanted and np.count_nonzero(frame.mask & (frame.depth_m > 0)) < config.min_keyframe_pixels:
        return False  # nothing to learn from (no depth in the mask): keep the last keyframe
    if hidden_share > config.max_hidden_share:
        return False  # mostly behind an occluder: the keyframe pool keeps a clearer view
    return bool(wanted)
