"""Loop-closure detection over the keyframe stream (README "Loop closure and pose-graph optimisation"): when to close a loop, and with what.

The canonical frame starts as the first keyframe. Once the geodesic distance of the current pose from
it has passed 180° − θ_kf/2 (the object has turned away and is coming back), every new keyframe tracks
the canonical frame's query points into itself; a loop closes when more than ``visibility`` of them
survive, or more than ``visibility_near`` while the distance is back under ``near_deg``. Sequences
with more than ``max_low_texture_fraction`` low-texture keyframes are skipped (their tracks are dense
matches, too weak to close a loop on). After a closure the canonical frame becomes the latest keyframe.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gtr.geometry import geodesic_deg


@dataclass
class PGOConfig:
    enabled: bool = False                    # pgo=on|off: close loops online, while tracking
    offline: bool = False                    # pgo=offline: close them after tracking, over the stored keyframes
    visibility: float = 0.9                  # canonical query points surviving in the current keyframe
    visibility_near: float = 0.5             # ... enough once the distance is back under near_deg
    near_deg: float = 90.0
    max_low_texture_fraction: float = 0.2
    kernel: str = "cauchy"                   # per-correspondence robust kernel: huber | cauchy | none
    deltas_px: tuple[float, ...] = (32.0, 8.0, 2.0)  # graduated kernel thresholds, wide to narrow
    iterations: int = 10                     # LM iterations per threshold
    max_matches_per_edge: int = 200
    consecutive_edges: str = "estimated"     # estimated: the refined relative pose; tracked: raw LK / dense matches
    closing_edge: str = "refined"            # refined: current keyframe refined against the canonical one; tracked: LK
    drift_deg_per_keyframe: float = 1.0      # loop-edge verification gate (see gtr.pgo.graph)
    min_gate_deg: float = 3.0

    def __post_init__(self) -> None:
        self.deltas_px = tuple(float(d) for d in self.deltas_px)
        if self.closing_edge not in ("refined", "tracked"):
            raise ValueError(f"pgo.closing_edge must be refined or tracked. Got {self.closing_edge!r}")
        if self.consecutive_edges not in ("estimated", "tracked"):
            raise ValueError(f"pgo.consecutive_edges must be estimated or tracked. Got {self.consecutive_edges!r}")


@dataclass
class LoopDetector:
    """State of the loop-closure trigger; ``canonical`` indexes the tracker's keyframe list."""

    config: PGOConfig = field(default_factory=PGOConfig)
    keyframe_rotation_deg: float = 10.0
    canonical: int = 0
    armed: bool = False
    closures: int = 0

    def distance_deg(self, canonical_pose: np.ndarray, pose: np.ndarray) -> float:
        return float(geodesic_deg(pose[:3, :3], canonical_pose[:3, :3]))

    def should_measure(self, canonical_pose: np.ndarray, pose: np.ndarray, low_texture_fraction: float) -> bool:
        """Update the arming state; True when the canonical frame's visibility should be measured now."""
        if self.distance_deg(canonical_pose, pose) > 180.0 - self.keyframe_rotation_deg / 2:
            self.armed = True
        return self.armed and low_texture_fraction <= self.config.max_low_texture_fraction

    def triggers(self, canonical_pose: np.ndarray, pose: np.ndarray, visibility: float) -> bool:
        cfg = self.config
        return visibility > cfg.visibility or (self.distance_deg(canonical_pose, pose) < cfg.near_deg
                                               and visibility > cfg.visibility_near)

    def closed(self, latest_keyframe: int) -> None:
        self.canonical, self.armed = latest_keyframe, False
        self.closures += 1


def reexpress_poses(poses: np.ndarray, is_keyframe: np.ndarray, corrected: dict[int, np.ndarray]) -> np.ndarray:
    """Poses [N, 4, 4] of frames 0..N−1 after a pose-graph correction of their keyframes.

    Each frame was tracked against the last keyframe at or before it; it keeps its pose relative to that
    keyframe: T_f' = T_k' · T_k⁻¹ · T_f. Frames before the first corrected keyframe are unchanged.
    ``corrected`` maps keyframe frame indices to their new poses.
    """
    out = np.array(poses, np.float64, copy=True)
    reference = None
    for f in range(len(out)):
        if is_keyframe[f]:
            reference = f
        if reference is not None and reference in corrected:
            out[f] = corrected[reference] @ np.linalg.inv(poses[reference]) @ poses[f]
    return out
