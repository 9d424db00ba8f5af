"""Per-frame tracking results and their flag bits (shared by the tracker and the run store)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FLAG_LOW_TEXTURE = 1        # appearance complexity below the threshold
FLAG_MASK_PROPAGATED = 2    # the frame had no mask; the tracker propagated one
FLAG_RELOCALISED = 4        # tracking against the last keyframe failed; re-localised on the keyframe pool
FLAG_LOST = 8               # no reliable estimate: the pose is the motion prediction (ICP-refined if possible)
FLAG_ICP_REJECTED = 16      # keyframe ICP result rejected (low fitness or implausible correction)
FLAG_DENSE = 32             # correspondences came from the dense matcher
FLAG_GS_REFINED = 64        # keyframe pose refined by 3DGS render-and-compare (refine=gs|auto)
FLAG_GS_REJECTED = 128      # 3DGS render-and-compare ran but its correction was rejected
FLAG_GEOMETRY_OVERRULED = 256  # a lost / re-localised pose fitted the model worse than ICP from the prediction
FLAG_COAST_STOPPED = 512    # lost, and the visible motion changed in the streak: the blind rotation no longer coasts
FLAG_ABSENT = 1024          # the object is not in view (too few masked depth pixels): the pose is held
FLAG_OCCLUDED = 2048        # an occluder hides more than ``occluded_share`` of the expected silhouette
FLAG_SPIN_BLIND = 4096      # the last refinement's geometry could not see some rotation (a symmetric object's spin)
FLAG_SILHOUETTE_OVERRULED = 8192  # the model left the given mask at the tracked pose; ICP from the prediction stayed in it
FLAG_SPIN_SCANNED = 16384   # the spin scan answered: the blind rotation (a symmetric object's spin) measured from the print

FLAG_NAMES = {FLAG_LOW_TEXTURE: "low_texture", FLAG_MASK_PROPAGATED: "mask_propagated",
              FLAG_RELOCALISED: "relocalised", FLAG_LOST: "lost", FLAG_ICP_REJECTED: "icp_rejected",
              FLAG_DENSE: "dense", FLAG_GS_REFINED: "gs_refined", FLAG_GS_REJECTED: "gs_rejected",
              FLAG_GEOMETRY_OVERRULED: "geometry_overruled", FLAG_COAST_STOPPED: "coast_stopped",
              FLAG_ABSENT: "absent", FLAG_OCCLUDED: "occluded", FLAG_SPIN_BLIND: "spin_blind",
              FLAG_SILHOUETTE_OVERRULED: "silhouette_overruled", FLAG_SPIN_SCANNED: "spin_scanned"}


def flag_names(flags: int) -> list[str]:
    return [name for bit, name in FLAG_NAMES.items() if flags & bit]


@dataclass
class FrameResult:
    """Per-frame tracker output. ``ob_in_cam`` is 4x4 float64 object-in-camera (metres);
    ``mask`` [H, W] bool is the object mask the tracker used (given or propagated)."""

    ob_in_cam: np.ndarray
    keyframe: bool = False
    appearance_complexity: float = float("nan")
    geometric_complexity: float = float("nan")
    flags: int = 0
    timings_ms: dict[str, float] = field(default_factory=dict)
    mask: np.ndarray | None = None
    # [H, W] bool: pixels of an occluder in front of the object (given, or found from the model's depth).
    occluder: np.ndarray | None = None
    # How far the pose can be trusted, in [0, 1]: the share of the frame's masked points within 4 mm of the
    # fused model at the pose, times 0.6 for a re-localised and 0.3 for a lost (predicted) frame.
    confidence: float = float("nan")
    # After a loop closure: the pose-graph-corrected pose of every keyframe so far (frame index -> 4x4).
    # Earlier frames are re-expressed relative to their (last preceding) keyframe by the caller.
    corrected_keyframes: dict[int, np.ndarray] = field(default_factory=dict)
