"""TEASER-style registration: accuracy against synthetic ground truth from 0 to 90 % outliers."""

from __future__ import annotations

import numpy as np
import pytest

from gtr.geometry import geodesic_deg, make_pose, rotation_about
from gtr.tracking.registration import compatibility_graph, kabsch, max_clique, maximum_clique, register


def correspondences(n: int, outlier_ratio: float, seed: int, noise_m: float = 0.001):
    rng = np.random.default_rng(seed)
    src = rng.uniform(-0.1, 0.1, (n, 3)) + [0, 0, 0.5]
    truth = make_pose(rotation_about(rng.normal(size=3), 0.4), rng.normal(size=3) * 0.03)
    dst = src @ truth[:3, :3].T + truth[:3, 3] + rng.normal(scale=noise_m, size=(n, 3))
    k = int(round(outlier_ratio * n))
    dst[:k] = rng.uniform(-0.1, 0.1, (k, 3)) + [0, 0, 0.5]
    return src, dst, truth, k


@pytest.mark.parametrize("outlier_ratio", [0.0, 0.3, 0.5, 0.7, 0.8, 0.9])
def test_accuracy_against_outliers(outlier_ratio):
    src, dst, truth, k = correspondences(200, outlier_ratio, seed=int(outlier_ratio * 10))
    result = register(src, dst, noise_bound=0.003)
    assert result.success
    assert geodesic_deg(result.transformation[:3, :3], truth[:3, :3]) < 0.5
    assert np.linalg.norm(result.transformation[:3, 3] - truth[:3, 3]) < 0.002
    inliers = set(result.inliers.tolist())
    true_inliers = set(range(k, 200))
    assert len(inliers & true_inliers) >= 0.9 * len(true_inliers) and len(inliers - true_inliers) <= 2


def test_caps_large_inputs():
    src, dst, truth, _ = correspondences(1500, 0.5, seed=3)
    result = register(src, dst, noise_bound=0.003, max_correspondences=300)
    assert result.success and geodesic_deg(result.transformation[:3, :3], truth[:3, :3]) < 0.5
    assert len(result.inliers) > 600  # inliers are re-selected over all 1500


def test_too_few_correspondences_fail_cleanly():
    result = register(np.zeros((2, 3)), np.zeros((2, 3)))
    assert not result.success and np.array_equal(result.transformation, np.eye(4))


def test_bad_shapes_are_an_error():
    with pytest.raises(ValueError, match="must both be"):
        register(np.zeros((5, 2)), np.zeros((5, 2)))


def test_exact_clique_on_small_graph():
    adjacency = np.zeros((8, 8), bool)
    clique = [1, 3, 4, 6]
    for i in clique:
        for j in clique:
            adjacency[i, j] = i != j
    adjacency[0, 2] = adjacency[2, 0] = True
    assert max_clique(adjacency).tolist() == clique


def test_maximum_clique_is_networkx_clique():
    """The bitset search returns networkx's max_weight_clique(weight=None) clique itself, ties included
    (the registration's inliers, and so every pose, depend on which of several maximum cliques is taken)."""
    nx = pytest.importorskip("networkx")
    rng = np.random.default_rng(7)
    ties = 0
    for trial in range(300):
        n = int(rng.integers(1, 41))
        upper = np.triu(rng.random((n, n)) < rng.uniform(0.1, 0.95), 1)
        if trial % 3 == 0:  # planted cliques of one size: several maximum cliques tie
            for _ in range(2):
                members = rng.choice(n, size=min(n, 5), replace=False)
                upper[np.ix_(members, members)] = True
            upper = np.triu(upper, 1)
        adjacency = upper | upper.T
        graph = nx.from_numpy_array(adjacency.astype(np.uint8))
        expected, size = nx.max_weight_clique(graph, weight=None)
        found = maximum_clique(adjacency)
        assert found.tolist() == sorted(expected), (trial, n)
        assert np.all(adjacency[np.ix_(found, found)] | np.eye(len(found), dtype=bool)) and len(found) == size
        ties += sum(len(c) == size for c in nx.find_cliques(graph)) > 1
    assert ties > 100
    assert maximum_clique(np.zeros((0, 0), bool)).tolist() == []


def test_compatibility_graph_and_kabsch():
    src, dst, truth, _ = correspondences(30, 0.0, seed=5, noise_m=0.0)
    assert compatibility_graph(src, dst, 1e-6).sum() == 30 * 29
    R, t = kabsch(src, dst)
    np.testing.assert_allclose(R, truth[:3, :3], atol=1e-9)
    np.testing.assert_allclose(t, truth[:3, 3], atol=1e-9)
