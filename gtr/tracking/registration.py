"""TEASER++-style robust registration of 3D-3D correspondences (Yang, Shi, Carlone 2020).

Pipeline: (1) pairwise length consistency — correspondences i, j are compatible when
| ‖a_i − a_j‖ − ‖b_i − b_j‖ | ≤ 2·noise_bound; (2) maximum clique of the compatibility graph (exact
branch and bound on small graphs, ``maximum_clique``; max-degree greedy on large ones); (3) rotation by graduated
non-convexity with a truncated-least-squares cost (GNC-TLS) on translation-invariant measurements
(pairwise differences inside the clique); (4) translation by component-wise median with TLS
refinement; (5) a least-squares polish on the final inliers.

Points are metres; the result maps source points onto target points: b ≈ R a + t.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gtr.geometry import make_pose

EXACT_CLIQUE_MAX_NODES = 40


@dataclass
class RegistrationResult:
    """``transformation`` 4x4 maps source into target; ``inliers`` index the input correspondences."""

    transformation: np.ndarray
    inliers: np.ndarray
    clique_size: int
    fitness: float          # inliers / correspondences
    inlier_rmse: float      # metres
    success: bool
    iterations: int = 0
    info: dict = field(default_factory=dict)


def kabsch(a: np.ndarray, b: np.ndarray, weights: np.ndarray | None = None, centred: bool = True
           ) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least-squares R, t with b ≈ R a + t (``centred=False``: rotation only, t = 0)."""
    w = np.ones(len(a)) if weights is None else np.asarray(weights, np.float64)
    total = max(w.sum(), 1e-12)
    if centred:
        ca = (w[:, None] * a).sum(axis=0) / total
        cb = (w[:, None] * b).sum(axis=0) / total
    else:
        ca = cb = np.zeros(3)
    H = ((a - ca) * w[:, None]).T @ (b - cb)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cb - R @ ca


def compatibility_graph(src: np.ndarray, dst: np.ndarray, noise_bound: float) -> np.ndarray:
    """[N, N] bool: pairs whose lengths agree within 2·noise_bound (diagonal False)."""
    d_src = np.linalg.norm(src[:, None] - src[None], axis=2)
    d_dst = np.linalg.norm(dst[:, None] - dst[None], axis=2)
    adjacency = np.abs(d_src - d_dst) <= 2.0 * noise_bound
    np.fill_diagonal(adjacency, False)
    return adjacency


def max_clique(adjacency: np.ndarray, exact_max_nodes: int = EXACT_CLIQUE_MAX_NODES) -> np.ndarray:
    """Indices of a maximum (exact when small) or large (greedy) clique of a symmetric bool graph."""
    n = len(adjacency)
    if n == 0:
        return np.zeros(0, np.int64)
    degree = adjacency.sum(axis=1)
    # k-core style pruning: a clique of size k needs members of degree >= k - 1.
    greedy = _greedy_clique(adjacency, degree)
    keep = np.flatnonzero(degree >= len(greedy) - 1)
    if len(keep) <= exact_max_nodes:
        exact = keep[maximum_clique(adjacency[np.ix_(keep, keep)])]
        return exact if len(exact) >= len(greedy) else greedy
    return greedy


def maximum_clique(adjacency: np.ndarray) -> np.ndarray:
    """Sorted indices of a maximum clique of a symmetric bool graph (diagonal False), by exact branch and
    bound with a greedy-colouring bound (Tavares et al.): the algorithm of networkx's
    ``max_weight_clique(G, weight=None)``, step for step in the same order, so it returns the same clique,
    on vertex sets held as Python-int bitsets instead of lists and graph lookups.

    Vertices are taken in decreasing degree (ties in index order); every candidate list of the search is a
    subsequence of that order, so bit ``k`` stands for the ``k``-th vertex of it and a list's first element
    is its lowest set bit, its last the highest."""
    n = len(adjacency)
    order = np.argsort(-adjacency.sum(axis=1), kind="stable")
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n)
    neighbours = [sum(1 << int(rank[j]) for j in np.flatnonzero(adjacency[v])) for v in order]
    best, best_size = 0, 0

    def independent_set(candidates: int) -> int:
        """Greedy: the first candidate, then the first of those not adjacent to any taken, ..."""
        taken = 0
        while candidates:
            v = (candidates & -candidates).bit_length() - 1
            taken |= 1 << v
            candidates &= ~(neighbours[v] | (1 << v))
        return taken

    def branching(candidates: int, target: int) -> int:
        """The candidates left once colour classes adding up to more than ``target`` are taken out: only
        these can lead to a clique larger than the incumbent."""
        colours = 0
        while candidates:
            colour = independent_set(candidates)
            colours += 1
            if colours > target:
                break
            candidates &= ~colour
        return candidates

    def expand(clique: int, size: int, candidates: int) -> None:
        nonlocal best, best_size
        if size > best_size:
            best, best_size = clique, size
        branch = branching(candidates, best_size - size)
        while branch:
            v = branch.bit_length() - 1
            branch &= ~(1 << v)
            candidates &= ~(1 << v)
            expand(clique | (1 << v), size + 1, candidates & neighbours[v])

    expand(0, 0, (1 << n) - 1)
    return np.sort(order[[k for k in range(n) if best >> k & 1]]).astype(np.int64)


def _greedy_clique(adjacency: np.ndarray, degree: np.ndarray) -> np.ndarray:
    """Peel the vertex of lowest degree until the survivors form a clique, then extend it to maximal.

    O(N²) in all; outliers (few consistent partners) go first, as in a k-core decomposition.
    """
    alive = np.ones(len(adjacency), bool)
    deg = degree.astype(np.int64).copy()
    count = len(adjacency)
    while count > 1:
        masked = np.where(alive, deg, np.iinfo(np.int64).max)
        v = int(np.argmin(masked))
        if masked[v] >= count - 1:
            break
        alive[v] = False
        deg -= adjacency[v]
        count -= 1
    clique = list(np.flatnonzero(alive))
    candidates = np.logical_and.reduce(adjacency[clique], axis=0) & ~alive
    while candidates.any():
        pick = int(np.flatnonzero(candidates)[0])
        clique.append(pick)
        candidates &= adjacency[pick]
        candidates[pick] = False
    return np.asarray(sorted(clique), np.int64)


def gnc_tls_rotation(a: np.ndarray, b: np.ndarray, bound: float, max_iterations: int = 100,
                     factor: float = 1.4) -> tuple[np.ndarray, np.ndarray, int]:
    """Rotation R with b ≈ R a under a TLS cost with threshold ``bound`` (GNC, Yang et al. 2020).

    Returns (R, weights in [0, 1], iterations).
    """
    weights = np.ones(len(a))
    R, _ = kabsch(a, b, weights, centred=False)
    residual_sq = np.sum((b - a @ R.T) ** 2, axis=1)
    bound_sq = bound * bound
    max_sq = residual_sq.max()
    if max_sq <= bound_sq:
        return R, weights, 0
    mu = bound_sq / max(2.0 * max_sq - bound_sq, 1e-12)
    iteration = 0
    for iteration in range(1, max_iterations + 1):
        upper = (mu + 1.0) / mu * bound_sq
        lower = mu / (mu + 1.0) * bound_sq
        new = np.where(residual_sq >= upper, 0.0, 1.0)
        middle = (residual_sq < upper) & (residual_sq > lower)
        new[middle] = bound * np.sqrt(mu * (mu + 1.0)) / np.sqrt(residual_sq[middle]) - mu
        if new.sum() < 3:
            break
        converged = np.abs(new - weights).sum() < 1e-6
        weights = new
        R, _ = kabsch(a, b, weights, centred=False)
        residual_sq = np.sum((b - a @ R.T) ** 2, axis=1)
        if converged:
            break
        mu *= factor
    return R, weights, iteration


def robust_translation(src: np.ndarray, dst: np.ndarray, R: np.ndarray, bound: float) -> np.ndarray:
    """Component-wise median of t_i = b_i − R a_i, then the mean of the t_i within ``bound`` of it."""
    candidates = dst - src @ R.T
    t = np.median(candidates, axis=0)
    close = np.linalg.norm(candidates - t, axis=1) <= bound
    return candidates[close].mean(axis=0) if close.sum() >= 3 else t


def register(src: np.ndarray, dst: np.ndarray, noise_bound: float = 0.005, max_correspondences: int = 500,
             min_inliers: int = 6, seed: int = 0, min_gate_m: float = 0.001) -> RegistrationResult:
    """Robustly estimate T with dst ≈ T · src from putative correspondences [N, 3] (metres).

    ``noise_bound`` is the largest error (metres) of an inlier point; above ``max_correspondences``
    a seeded random subset is used for the graph stage, and the final inliers are taken from all.
    """
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"src and dst must both be [N, 3]; got {src.shape} and {dst.shape}")
    n = len(src)
    failure = RegistrationResult(np.eye(4), np.zeros(0, np.int64), 0, 0.0, float("inf"), False)
    if n < 3:
        return failure
    subset = np.arange(n)
    if n > max_correspondences:
        subset = np.sort(np.random.default_rng(seed).choice(n, max_correspondences, replace=False))
    clique = subset[max_clique(compatibility_graph(src[subset], dst[subset], noise_bound))]
    if len(clique) < 3:
        return failure
    a, b = src[clique], dst[clique]
    # Translation-invariant measurements: differences along a fixed random tour of the clique.
    order = np.random.default_rng(seed + 1).permutation(len(clique))
    tims_a = a[np.roll(order, -1)] - a[order]
    tims_b = b[np.roll(order, -1)] - b[order]
    R, _, iterations = gnc_tls_rotation(tims_a, tims_b, 2.0 * noise_bound)
    t = robust_translation(a, b, R, noise_bound)
    # Polish on every correspondence consistent with the estimate (an inlier's error is <= noise_bound).
    residual = np.linalg.norm(dst - (src @ R.T + t), axis=1)
    inliers = np.flatnonzero(residual <= noise_bound)
    # Then tighten the gate to the noise actually observed (3x the median inlier residual, at
    # least ``min_gate_m``), so that wrong-but-consistent matches within the bound lose their vote.
    gate = noise_bound
    for _ in range(3):
        if len(inliers) < 3:
            break
        R, t = kabsch(src[inliers], dst[inliers])
        residual = np.linalg.norm(dst - (src @ R.T + t), axis=1)
        gate = float(np.clip(3.0 * np.median(residual[inliers]), min(min_gate_m, noise_bound), noise_bound))
        inliers = np.flatnonzero(residual <= gate)
    rmse = float(np.sqrt(np.mean(residual[inliers] ** 2))) if len(inliers) else float("inf")
    return RegistrationResult(
        transformation=make_pose(R, t), inliers=inliers, clique_size=len(clique), fitness=len(inliers) / n,
        inlier_rmse=rmse, success=len(inliers) >= min_inliers, iterations=iterations, info={"gate_m": gate},
    )
