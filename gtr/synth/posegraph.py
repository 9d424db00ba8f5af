"""Synthetic keyframe pose graphs with known ground truth: a turntable loop with biased edges.

Consecutive edges measure a relative motion biased by a small object-frame rotation (so chaining them
drifts, as tracking does); the closing edge (N−1 → 0) is exact; an optional false loop edge is
self-consistent but wrong. Correspondences are pixels of a textured sphere, with 0.3 px noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtr.geometry import make_pose, rotation_about
from gtr.pgo.graph import EdgeMatches
from gtr.synth.render import default_intrinsics


@dataclass
class SyntheticGraph:
    K: np.ndarray
    gt: np.ndarray        # [N, 4, 4] true object-in-camera poses
    drifted: np.ndarray   # [N, 4, 4] the biased edges chained from node 0 (the tracker's view)
    edges: list[EdgeMatches]
    false_edge: int | None  # index into edges of the false loop edge


def turntable_graph(nodes: int = 40, matches: int = 200, bias_deg: float = 0.25, bias_m: float = 5e-4,
                    false_edge: tuple[int, int] | None = (10, 13), false_deg: float = 15.0, noise_px: float = 0.3,
                    seed: int = 0) -> SyntheticGraph:
    rng = np.random.default_rng(seed)
    K = default_intrinsics()
    surface = rng.normal(size=(4000, 3))
    surface *= 0.06 / np.linalg.norm(surface, axis=1, keepdims=True)
    y, x = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    gt = np.array([make_pose(rotation_about(y, 2 * np.pi * k / nodes) @ rotation_about(x, 0.3),
                             np.array([0.01, -0.02, 0.5])) for k in range(nodes)])
    bias = make_pose(rotation_about(y, np.deg2rad(bias_deg)), np.array([bias_m, 0.0, 0.0]))

    def project(points: np.ndarray) -> np.ndarray:
        return points[:, :2] / points[:, 2:] * np.diag(K)[:2] + K[:2, 2]

    def edge(i: int, j: int, motion: np.ndarray) -> EdgeMatches:
        cam_i = surface @ gt[i][:3, :3].T + gt[i][:3, 3]
        facing_i = ((surface @ gt[i][:3, :3].T) * cam_i).sum(1) < 0
        cam_j = cam_i @ motion[:3, :3].T + motion[:3, 3]
        facing_j = ((surface @ (motion[:3, :3] @ gt[i][:3, :3]).T) * cam_j).sum(1) < 0
        pick = rng.choice(np.flatnonzero(facing_i & facing_j), size=matches, replace=False)
        return EdgeMatches(i, j, project(cam_i[pick]) + rng.normal(scale=noise_px, size=(matches, 2)),
                           cam_i[pick, 2], project(cam_j[pick]) + rng.normal(scale=noise_px, size=(matches, 2)))

    edges, drifted = [], [gt[0]]
    for k in range(nodes - 1):
        measured = gt[k + 1] @ bias @ np.linalg.inv(gt[k])          # biased in keyframe k+1's object frame
        edges.append(edge(k, k + 1, measured))
        drifted.append(measured @ drifted[-1])
    edges.append(edge(nodes - 1, 0, gt[0] @ np.linalg.inv(gt[nodes - 1])))
    index = None
    if false_edge is not None:
        i, j = false_edge
        wrong = gt[j] @ make_pose(rotation_about(y, np.deg2rad(false_deg)), np.zeros(3)) @ np.linalg.inv(gt[i])
        edges.append(edge(i, j, wrong))
        index = len(edges) - 1
    return SyntheticGraph(K, gt, np.array(drifted), edges, index)
