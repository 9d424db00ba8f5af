"""Sparse reprojection pose graph over keyframes, solved by Levenberg–Marquardt (block normal equations).

Nodes are keyframe poses T_k (object-in-camera, 4x4). An edge (i, j) carries 2D correspondences: pixel
s_m in keyframe i with its depth d_m there, and the pixel t_m where the same surface point was tracked in
keyframe j. The residual of a correspondence is the reprojection error in pixels,

    r_m = π(K · T_j T_i⁻¹ · d_m K⁻¹ [s_m, 1]) − t_m,

shaped [M, 2] so the robust kernel acts per correspondence. Residuals are invariant to T_k → T_k G
(the object frame is a gauge), so all nodes are free and the result is re-anchored afterwards so that
the first node keeps its pose. The default solver assembles the normal equations from analytic
per-correspondence 2x12 Jacobian blocks; ``solver="pypose"`` runs ``pp.optim.LM`` on the same module
instead (a cross-check), its Jacobian taken in forward mode (6N columns, one batched pass) rather than
reverse mode (2M rows: O(M²) time and memory).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np
import pypose as pp
import torch
from torch import nn

from gtr.lie import se3_exp_torch
from gtr.lm import KERNELS, Linearisation, levenberg_marquardt, robust_cost, robust_weights


@dataclass
class EdgeMatches:
    """Tracked correspondences from keyframe ``i`` to keyframe ``j`` (indices into the node list)."""

    i: int
    j: int
    src_px: np.ndarray    # [m, 2] pixels in keyframe i
    src_depth: np.ndarray  # [m] metres, keyframe i's depth at src_px
    dst_px: np.ndarray    # [m, 2] pixels in keyframe j

    def __post_init__(self) -> None:
        m = len(self.src_px)
        if self.src_px.shape != (m, 2) or self.dst_px.shape != (m, 2) or self.src_depth.shape != (m,):
            raise ValueError(f"edge ({self.i}, {self.j}): src_px [m, 2], src_depth [m], dst_px [m, 2] expected. "
                             f"Got {self.src_px.shape}, {self.src_depth.shape}, {self.dst_px.shape}")


def edge_motion(edge: EdgeMatches, K: np.ndarray, reprojection_px: float = 3.0) -> np.ndarray | None:
    """Camera-i-to-camera-j motion (4x4) measured by the edge alone (PnP-RANSAC); None if it fails."""
    if len(edge.src_px) < 6:
        return None
    rays = (edge.src_px - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])
    points = np.concatenate([rays * edge.src_depth[:, None], edge.src_depth[:, None]], 1)
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(points.astype(np.float64), edge.dst_px.astype(np.float64),
                                                 K.astype(np.float64), None, reprojectionError=reprojection_px,
                                                 iterationsCount=200, flags=cv2.SOLVEPNP_EPNP)
    if not ok or inliers is None or len(inliers) < 6:
        return None
    motion = np.eye(4)
    motion[:3, :3] = cv2.Rodrigues(rvec)[0]
    motion[:3, 3] = tvec[:, 0]
    return motion


def verify_loop_edges(poses: np.ndarray, edges: list[EdgeMatches], K: np.ndarray,
                      drift_deg_per_keyframe: float = 1.0, min_gate_deg: float = 3.0) -> list[bool]:
    """Which edges to keep. Consecutive edges (|i − j| = 1) always; an edge between distant keyframes
    only when its own measured motion agrees with the chain's (the current poses) within the drift the
    chain can have accumulated between them: max(min_gate_deg, drift_deg_per_keyframe · keyframes apart).
    A false loop closure is self-consistent, so a robust kernel alone cannot tell it from a true one."""
    keep = []
    for e in edges:
        apart = abs(e.i - e.j)
        apart = min(apart, len(poses) - apart) if apart > 1 else apart
        if abs(e.i - e.j) == 1:
            keep.append(True)
            continue
        measured = edge_motion(e, K)
        if measured is None:
            keep.append(False)
            continue
        chain = poses[e.j] @ np.linalg.inv(poses[e.i])
        gap = float(np.degrees(np.arccos(np.clip((np.trace(measured[:3, :3].T @ chain[:3, :3]) - 1) / 2, -1, 1))))
        # Along the chain the two ends are |i − j| keyframes apart (the closing edge spans the whole loop).
        keep.append(gap <= max(min_gate_deg, drift_deg_per_keyframe * abs(e.i - e.j)))
    return keep


@dataclass
class PGOResult:
    poses: np.ndarray          # [N, 4, 4] optimised object-in-camera poses (node 0 unchanged)
    initial_rmse_px: float     # robust-free RMS reprojection error before and after
    final_rmse_px: float
    iterations: int            # accepted Levenberg–Marquardt steps, all kernel thresholds together
    seconds: float
    edge_median_px: np.ndarray  # [E] median reprojection error per edge after optimisation
    edges_kept: np.ndarray      # [E] bool: edges that passed the loop verification


class ReprojectionGraph(nn.Module):
    """The pose graph as a module whose forward returns per-correspondence residuals [M, 2] (pixels).

    Parameters: a tangent ξ_k = [ω_k, τ_k] [N, 6] per node (rotation vector, translation) applied in the
    object frame, T_k = T0_k · Exp(ξ_k) (``gtr.lie``), so a rotation turns the object about its own origin.
    """

    def __init__(self, poses: np.ndarray, edges: list[EdgeMatches], K: np.ndarray):
        super().__init__()
        dtype = torch.float64
        self.register_buffer("base", torch.tensor(np.asarray(poses), dtype=dtype))  # a copy: solving folds into it
        self.tangent = nn.Parameter(torch.zeros(len(poses), 6, dtype=dtype))
        Kt = torch.as_tensor(K, dtype=dtype)
        cat = (lambda arrays, width: np.concatenate(arrays) if arrays else np.zeros((0,) + width))
        src = cat([e.src_px for e in edges], (2,))
        depth = cat([e.src_depth for e in edges], ())
        rays = (torch.as_tensor(src, dtype=dtype) - Kt[:2, 2]) / torch.stack([Kt[0, 0], Kt[1, 1]])
        z = torch.as_tensor(depth, dtype=dtype)[:, None]
        self.register_buffer("points_i", torch.cat([rays * z, z], 1))                    # [M, 3] camera i
        self.register_buffer("dst_px", torch.as_tensor(cat([e.dst_px for e in edges], (2,)), dtype=dtype))
        self.register_buffer("K", Kt)
        self.register_buffer("node_i", torch.as_tensor(cat([[e.i] * len(e.src_px) for e in edges], ()), dtype=torch.long))
        self.register_buffer("node_j", torch.as_tensor(cat([[e.j] * len(e.src_px) for e in edges], ()), dtype=torch.long))

    def node_matrices(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(rotations [N, 3, 3], translations [N, 3]) of the current object-in-camera poses."""
        moved = self.base @ se3_exp_torch(self.tangent)
        return moved[:, :3, :3], moved[:, :3, 3]

    def forward(self, _input: torch.Tensor | None = None) -> torch.Tensor:
        rotation, translation = self.node_matrices()
        r_i, t_i = rotation[self.node_i], translation[self.node_i]
        r_j, t_j = rotation[self.node_j], translation[self.node_j]
        points_obj = ((self.points_i - t_i)[:, None, :] @ r_i)[:, 0]                    # R_iᵀ (x − t_i)
        points_j = (r_j @ points_obj[..., None])[..., 0] + t_j
        z = points_j[:, 2:].clamp_min(1e-6)
        projected = points_j[:, :2] / z * torch.stack([self.K[0, 0], self.K[1, 1]]) + self.K[:2, 2]
        return projected - self.dst_px

    def poses(self) -> np.ndarray:
        with torch.no_grad():
            rotation, translation = self.node_matrices()
        out = np.tile(np.eye(4), (len(rotation), 1, 1))
        out[:, :3, :3] = rotation.numpy()
        out[:, :3, 3] = translation.numpy()
        return out


def correspondence_jacobians(graph: ReprojectionGraph) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(residuals [M, 2], J_i [M, 2, 6], J_j [M, 2, 6]) at the current tangent = 0 (analytic).

    With T_k = T0_k · Exp([ω, τ]) (at ξ = 0 the first derivatives of [R(ω) | τ]): the object-frame point
    P = T_i⁻¹ x_i moves by dP = [P]× dω_i − dτ_i, the point in camera j by R_j (dP − [P]× dω_j + dτ_j),
    then through the pinhole Jacobian.
    """
    rotation, translation = graph.node_matrices()
    r_i, t_i = rotation[graph.node_i], translation[graph.node_i]
    r_j, t_j = rotation[graph.node_j], translation[graph.node_j]
    points_obj = ((graph.points_i - t_i)[:, None, :] @ r_i)[:, 0]
    points_j = (r_j @ points_obj[..., None])[..., 0] + t_j
    x, y, z = points_j.unbind(1)
    z = z.clamp_min(1e-6)
    fx, fy = graph.K[0, 0], graph.K[1, 1]
    zero = torch.zeros_like(z)
    proj = torch.stack([torch.stack([fx / z, zero, -fx * x / z ** 2], 1),
                        torch.stack([zero, fy / z, -fy * y / z ** 2], 1)], 1)                # [M, 2, 3]
    px, py, pz = points_obj.unbind(1)
    skew = torch.stack([zero, -pz, py, pz, zero, -px, -py, px, zero], 1).reshape(-1, 3, 3)  # [P]×
    eye = torch.eye(3, dtype=z.dtype).expand_as(skew)
    a = proj @ r_j                                                                            # [M, 2, 3]
    jac_i = torch.cat([a @ skew, -a], 2)
    jac_j = torch.cat([-a @ skew, a @ eye], 2)
    residual = torch.stack([fx * x / z + graph.K[0, 2], fy * y / z + graph.K[1, 2]], 1) - graph.dst_px
    return residual, jac_i, jac_j


def _normal_equations(graph: ReprojectionGraph, kernel: str, delta_px: float
                      ) -> tuple[torch.Tensor, torch.Tensor, float]:
    """Dense (6N x 6N) Gauss–Newton system assembled from the per-correspondence 2x12 blocks."""
    residual, jac_i, jac_j = correspondence_jacobians(graph)
    norms = residual.norm(dim=1)
    w = robust_weights(norms, kernel, delta_px)[:, None, None]
    n = graph.base.shape[0]
    blocks = {"ii": (jac_i, jac_i, graph.node_i, graph.node_i), "ij": (jac_i, jac_j, graph.node_i, graph.node_j),
              "ji": (jac_j, jac_i, graph.node_j, graph.node_i), "jj": (jac_j, jac_j, graph.node_j, graph.node_j)}
    hessian = torch.zeros(n * n, 6, 6, dtype=residual.dtype)
    for left, right, row, col in blocks.values():
        hessian.index_add_(0, row * n + col, left.transpose(1, 2) @ (w * right))
    hessian = hessian.reshape(n, n, 6, 6).permute(0, 2, 1, 3).reshape(6 * n, 6 * n)
    gradient = torch.zeros(n, 6, dtype=residual.dtype)
    wr = w[..., 0] * residual
    gradient.index_add_(0, graph.node_i, (jac_i.transpose(1, 2) @ wr[..., None])[..., 0])
    gradient.index_add_(0, graph.node_j, (jac_j.transpose(1, 2) @ wr[..., None])[..., 0])
    return hessian, gradient.reshape(-1), robust_cost(norms, kernel, delta_px)


def _retract(base: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
    """The poses [N, 4, 4] after the tangent step [(N − 1) · 6] on every node but the gauge node 0:
    T_k ← T_k · Exp(ξ_k) (object frame, ``gtr.lie``)."""
    tangent = torch.cat([torch.zeros(6, dtype=step.dtype), step]).reshape(-1, 6)
    return base @ se3_exp_torch(tangent)


def solve_block_sparse(graph: ReprojectionGraph, kernel: str, deltas_px: tuple[float, ...], iterations: int,
                       min_improvement: float) -> int:
    """Levenberg–Marquardt on the graph, node 0 held as the gauge, with a graduated robust kernel:
    the threshold walks down ``deltas_px`` (wide first, so a loop-closing edge with a large initial error
    is not mistaken for an outlier; narrow last, so a wrong edge is). At each threshold up to
    ``iterations`` accepted steps, until one improves the cost by less than ``min_improvement`` (relative)
    or six tries in a row fail. Returns the accepted steps."""
    total = 0
    damping = 1e-4

    def at(base: torch.Tensor) -> ReprojectionGraph:
        graph.base.copy_(base)
        return graph

    for delta in deltas_px:
        def linearise(base: torch.Tensor) -> Linearisation:
            hessian, gradient, cost = _normal_equations(at(base), kernel, delta)
            return Linearisation(hessian[6:, 6:], gradient[6:], cost)

        with torch.no_grad():
            result = levenberg_marquardt(
                graph.base.clone(), linearise, _retract,
                cost=lambda base: robust_cost(at(base)().norm(dim=1), kernel, delta),
                converged=lambda _step, before, after: (before - after) / max(before, 1e-12) < min_improvement,
                damping=damping, min_damping=1e-9, max_steps=iterations, max_rejections=6)
            graph.base.copy_(result.state)
        damping, total = result.damping, total + result.steps
    return total


def _kernel(name: str, delta_px: float):
    if name == "huber":
        return pp.optim.kernel.Huber(delta=delta_px)
    if name == "cauchy":
        return pp.optim.kernel.Cauchy(delta=delta_px)
    if name == "none":
        return None
    raise ValueError(f"kernel must be one of {KERNELS}. Got {name!r}")


def optimise_pose_graph(poses: np.ndarray, edges: list[EdgeMatches], K: np.ndarray, kernel: str = "cauchy",
                        deltas_px: tuple[float, ...] = (32.0, 8.0, 2.0), iterations: int = 10,
                        min_improvement: float = 1e-5, solver: str = "block", verify: bool = True,
                        drift_deg_per_keyframe: float = 1.0, min_gate_deg: float = 3.0) -> PGOResult:
    """Optimise keyframe poses [N, 4, 4] (object-in-camera) against the edges' reprojection errors.

    Edges between distant keyframes are first verified against the chain (:func:`verify_loop_edges`).

    solver: "block" — Levenberg–Marquardt on normal equations assembled from analytic per-correspondence
    2x12 Jacobian blocks (fast; graduated kernel over ``deltas_px``); "pypose" — ``pp.optim.LM`` on the
    same module with a forward-mode dense Jacobian at the last threshold (a cross-check; ~2 s per step at
    60 keyframes x 200 correspondences).
    """
    poses = np.asarray(poses, np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be [N, 4, 4]. Got {poses.shape}")
    for e in edges:
        if not (0 <= e.i < len(poses) and 0 <= e.j < len(poses)) or e.i == e.j:
            raise ValueError(f"edge ({e.i}, {e.j}) does not join two of the {len(poses)} nodes")
    start = time.perf_counter()
    all_edges = edges
    kept = np.array(verify_loop_edges(poses, edges, K, drift_deg_per_keyframe, min_gate_deg) if verify
                    else [True] * len(edges), bool)
    edges = [e for e, k in zip(edges, kept) if k]
    graph = ReprojectionGraph(poses, edges, K)
    with torch.no_grad():
        initial = float(graph().square().sum(1).mean().sqrt()) if len(graph.dst_px) else 0.0
    done = 0
    if len(graph.dst_px) and solver == "block":
        done = solve_block_sparse(graph, kernel, tuple(deltas_px), iterations, min_improvement)
    elif len(graph.dst_px) and solver == "pypose":
        optimiser = pp.optim.LM(graph, kernel=_kernel(kernel, deltas_px[-1]), vectorize=True)
        optimiser.jackwargs["strategy"] = "forward-mode"
        last = float("inf")
        for done in range(1, iterations + 1):
            loss = float(optimiser.step(input=None))
            if last - loss < min_improvement * max(last, 1e-12):
                break
            last = loss
    elif solver not in ("block", "pypose"):
        raise ValueError(f"solver must be 'block' or 'pypose'. Got {solver!r}")
    optimised = graph.poses()
    # Re-anchor the gauge: node 0 keeps its input pose (T_k -> T_k · T_0'^-1 · T_0).
    optimised = optimised @ np.linalg.inv(optimised[0]) @ poses[0]
    final = ReprojectionGraph(optimised, all_edges, K)
    with torch.no_grad():
        residual = final().norm(dim=1).numpy() if len(final.dst_px) else np.zeros(0)
    sizes = np.cumsum([0] + [len(e.src_px) for e in all_edges])
    medians = np.array([np.median(residual[a:b]) if b > a else np.nan for a, b in zip(sizes[:-1], sizes[1:])])
    used = np.concatenate([[k] * len(e.src_px) for e, k in zip(all_edges, kept)]).astype(bool) if all_edges \
        else np.zeros(0, bool)
    rmse = float(np.sqrt(np.mean(residual[used] ** 2))) if used.any() else 0.0
    return PGOResult(optimised, initial, rmse, done, time.perf_counter() - start, medians, kept)
