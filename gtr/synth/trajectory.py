"""Turntable-then-tilt object trajectories (object-in-camera poses).

The object spins ``turn_deg`` (360°) about its up axis on a virtual turntable over the first ``turn_fraction`` of
the frames, then tilts away from the camera so that its bottom comes into view. The camera looks
down at the turntable by ``pitch_deg``; the object centre sits ``distance_m`` in front of the camera
and drifts by a few centimetres so that translation is exercised too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtr.geometry import make_pose, rotation_about


@dataclass(frozen=True)
class TurntableTrajectory:
    distance_m: float = 0.5
    pitch_deg: float = 20.0
    turn_fraction: float = 0.75
    tilt_deg: float = 110.0
    drift_m: tuple[float, float, float] = (0.02, 0.01, 0.02)
    start_yaw_deg: float = 20.0
    turn_deg: float = 360.0          # total turntable yaw (short test sequences turn less)

    def table_in_cam(self) -> np.ndarray:
        """3x3 rotation of the turntable frame (z up, x = camera x) in the camera frame."""
        pitch = np.radians(self.pitch_deg)
        up = np.array([0.0, -np.cos(pitch), -np.sin(pitch)])
        x_axis = np.array([1.0, 0.0, 0.0])
        return np.column_stack([x_axis, np.cross(up, x_axis), up])

    def angles(self, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
        """(yaw, tilt) in radians for each frame."""
        index = np.arange(n_frames, dtype=np.float64)
        n_turn = max(1, int(round(self.turn_fraction * n_frames)))
        yaw = np.radians(self.turn_deg) * np.clip(index / n_turn, 0.0, 1.0)
        rest = max(1, n_frames - 1 - n_turn)
        progress = np.clip((index - n_turn) / rest, 0.0, 1.0)
        smooth = progress * progress * (3.0 - 2.0 * progress)
        tilt = -np.radians(self.tilt_deg) * smooth
        return yaw, tilt

    def poses(self, n_frames: int) -> np.ndarray:
        """[N, 4, 4] ob_in_cam for frames 0..N-1."""
        table = self.table_in_cam()
        yaw, tilt = self.angles(n_frames)
        start = rotation_about([0, 0, 1], np.radians(self.start_yaw_deg))
        phase = 2 * np.pi * np.arange(n_frames) / max(n_frames, 1)
        drift = np.asarray(self.drift_m)
        poses = np.empty((n_frames, 4, 4))
        for i in range(n_frames):
            rot = table @ rotation_about([1, 0, 0], tilt[i]) @ rotation_about([0, 0, 1], yaw[i]) @ start
            offset = drift * np.array([np.sin(phase[i]), np.sin(2 * phase[i]), np.sin(phase[i] + 1.0)])
            poses[i] = make_pose(rot, np.array([0.0, 0.0, self.distance_m]) + offset)
        return poses
