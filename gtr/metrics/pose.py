"""Pose metrics as in BundleSDF's evaluation: first-frame alignment, rotation/translation error, ADD, ADD-S.

All poses are [N, 4, 4] ob_in_cam (metres). The prediction lives in its own object frame (frame 0's
centroid, README "Input", conventions); first-frame alignment expresses it in the GT object frame:
``aligned_t = P_t · P_0⁻¹ · G_0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from gtr.geometry import geodesic_deg, invert_pose

AUC_MAX_THRESHOLD_M = 0.1


def align_first_frame(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """[N, 4, 4] predicted poses re-expressed in the GT object frame via frame 0."""
    return pred @ invert_pose(pred[0]) @ gt[0]


def rotation_errors_deg(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """[N] geodesic rotation error in degrees (arccos argument clipped to [-1, 1])."""
    return geodesic_deg(pred[:, :3, :3], gt[:, :3, :3])


def translation_errors_mm(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """[N] Euclidean distance between the translations, in millimetres."""
    return np.linalg.norm(pred[:, :3, 3] - gt[:, :3, 3], axis=1) * 1000.0


def add_errors(pred: np.ndarray, gt: np.ndarray, model_points: np.ndarray) -> np.ndarray:
    """[N] ADD (metres): mean distance between model points [M, 3] moved by each pose pair."""
    moved_pred = np.einsum("nij,mj->nmi", pred[:, :3, :3], model_points) + pred[:, None, :3, 3]
    moved_gt = np.einsum("nij,mj->nmi", gt[:, :3, :3], model_points) + gt[:, None, :3, 3]
    return np.linalg.norm(moved_pred - moved_gt, axis=2).mean(axis=1)


def adds_errors(pred: np.ndarray, gt: np.ndarray, model_points: np.ndarray) -> np.ndarray:
    """[N] ADD-S (metres): mean distance from each predicted model point to the nearest GT one."""
    errors = np.empty(len(pred))
    for i in range(len(pred)):
        moved_gt = model_points @ gt[i, :3, :3].T + gt[i, :3, 3]
        moved_pred = model_points @ pred[i, :3, :3].T + pred[i, :3, 3]
        errors[i] = cKDTree(moved_gt).query(moved_pred, k=1)[0].mean()
    return errors


def auc_percent(errors_m: np.ndarray, max_threshold_m: float = AUC_MAX_THRESHOLD_M) -> float:
    """Area under the accuracy-vs-threshold curve for thresholds in [0, max], in percent (YCB-Video style).

    Non-finite errors (failed frames) count as misses.
    """
    thresholds = np.linspace(0.0, max_threshold_m, 1001)
    errors = np.where(np.isfinite(errors_m), errors_m, np.inf)
    accuracy = (errors[None, :] <= thresholds[:, None]).mean(axis=1)
    return float(np.trapezoid(accuracy, thresholds) / max_threshold_m * 100.0)


@dataclass
class PoseMetrics:
    """Means over the frames with a finite prediction; ``missing`` counts the others (they fail the AUCs)."""

    R_err_deg: float
    T_err_mm: float
    ADD_auc: float
    ADDS_auc: float
    missing: int
    per_frame: dict[str, list[float]] = field(default_factory=dict, repr=False)

    def summary(self) -> dict:
        return {"R_err_deg": self.R_err_deg, "T_err_mm": self.T_err_mm, "ADD_auc": self.ADD_auc,
                "ADDS_auc": self.ADDS_auc, "missing_frames": self.missing}


def evaluate_poses(pred: np.ndarray, gt: np.ndarray, model_points: np.ndarray) -> PoseMetrics:
    """Align ``pred`` to ``gt`` by frame 0, then compute every pose metric.

    ``model_points`` [M, 3] are GT-object-frame points (e.g. ~2000 samples of the GT mesh surface).
    """
    pred = np.asarray(pred, np.float64)
    gt = np.asarray(gt, np.float64)
    if pred.shape != gt.shape or pred.shape[1:] != (4, 4):
        raise ValueError(f"pred and gt must both be [N, 4, 4]; got {pred.shape} and {gt.shape}")
    if not np.all(np.isfinite(pred[0])):
        raise ValueError("the first predicted pose is not finite; first-frame alignment needs it")
    finite = np.all(np.isfinite(pred.reshape(len(pred), -1)), axis=1)
    aligned = align_first_frame(np.where(finite[:, None, None], pred, np.eye(4)), gt)
    rot = np.where(finite, rotation_errors_deg(aligned, gt), np.nan)
    trans = np.where(finite, translation_errors_mm(aligned, gt), np.nan)
    add = np.where(finite, add_errors(aligned, gt, model_points), np.inf)
    adds = np.where(finite, adds_errors(aligned, gt, model_points), np.inf)
    return PoseMetrics(
        R_err_deg=float(np.nanmean(rot)), T_err_mm=float(np.nanmean(trans)),
        ADD_auc=auc_percent(add), ADDS_auc=auc_percent(adds), missing=int((~finite).sum()),
        per_frame={"R_err_deg": _json_list(rot), "T_err_mm": _json_list(trans), "ADD_m": _json_list(add),
                   "ADDS_m": _json_list(adds)},
    )


def _json_list(values: np.ndarray) -> list[float | None]:
    """Floats for JSON, with None for failed (non-finite) frames."""
    return [float(v) if np.isfinite(v) else None for v in values]
