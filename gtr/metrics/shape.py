"""Shape metrics between a reconstructed mesh and the GT mesh (both in the GT object frame, metres).

Distances go from points sampled on one mesh to the *surface* of the other (exact point-to-triangle
distance through open3d's RaycastingScene), so identical meshes score 0 and sampling density does
not bias the result; Chamfer distance is the mean of the two directional mean distances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import trimesh

DEFAULT_SAMPLES = 30_000
F_SCORE_THRESHOLD_M = 0.005


def sample_surface(mesh: trimesh.Trimesh, count: int, seed: int = 0) -> np.ndarray:
    """[count, 3] points uniformly distributed over the mesh surface (area-weighted, seeded)."""
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(points, np.float64)


def distances_to_surface(points: np.ndarray, mesh: trimesh.Trimesh) -> np.ndarray:
    """[N] unsigned distance (metres) from each point to the nearest point of ``mesh``'s surface."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy().astype(np.float64)


@dataclass
class ShapeMetrics:
    chamfer_mm: float
    f_score: float
    precision: float
    recall: float
    threshold_mm: float
    samples: int

    def summary(self) -> dict:
        return {"CD_mm": self.chamfer_mm, "F_score": self.f_score, "precision": self.precision,
                "recall": self.recall, "F_threshold_mm": self.threshold_mm, "samples": self.samples}


def evaluate_shape(pred: trimesh.Trimesh, gt: trimesh.Trimesh, samples: int = DEFAULT_SAMPLES,
                   threshold_m: float = F_SCORE_THRESHOLD_M, seed: int = 0) -> ShapeMetrics:
    """Chamfer distance (mm) and F-score at ``threshold_m`` between two meshes in the same frame."""
    if len(pred.faces) == 0:
        raise ValueError("the reconstructed mesh has no faces")
    pred_points = sample_surface(pred, samples, seed)
    gt_points = sample_surface(gt, samples, seed + 1)
    pred_to_gt = distances_to_surface(pred_points, gt)
    gt_to_pred = distances_to_surface(gt_points, pred)
    precision = float((pred_to_gt < threshold_m).mean())
    recall = float((gt_to_pred < threshold_m).mean())
    f_score = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    chamfer = 0.5 * (pred_to_gt.mean() + gt_to_pred.mean()) * 1000.0
    return ShapeMetrics(float(chamfer), f_score, precision, recall, threshold_m * 1000.0, samples)
