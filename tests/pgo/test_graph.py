"""Reprojection pose graph: analytic Jacobians, drift removal with a false loop edge, solver parity."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gtr.geometry import geodesic_deg
from gtr.pgo.graph import EdgeMatches, ReprojectionGraph, correspondence_jacobians, optimise_pose_graph
from gtr.synth.posegraph import turntable_graph


def _rotation_errors(poses, gt):
    return np.array([geodesic_deg(a[:3, :3], b[:3, :3]) for a, b in zip(poses, gt)])


def test_analytic_jacobians_match_autodiff():
    graph_data = turntable_graph(nodes=8, matches=30, false_edge=None)
    graph = ReprojectionGraph(graph_data.drifted, graph_data.edges, graph_data.K)
    _, jac_i, jac_j = correspondence_jacobians(graph)
    full = torch.func.jacfwd(lambda t: torch.func.functional_call(graph, {"tangent": t}, ()))(graph.tangent.detach())
    rows = torch.arange(len(jac_i))
    torch.testing.assert_close(full[rows, :, graph.node_i], jac_i)
    torch.testing.assert_close(full[rows, :, graph.node_j], jac_j)


def test_forty_keyframes_with_drift_and_a_false_loop_edge():
    data = turntable_graph(nodes=40, matches=200)
    before = _rotation_errors(data.drifted, data.gt)
    result = optimise_pose_graph(data.drifted, data.edges, data.K)
    after = _rotation_errors(result.poses, data.gt)
    assert before.mean() > 4.0                       # the injected drift: ~10° at the end of the loop
    assert after.mean() <= 0.2 * before.mean()       # at least 80 % of it removed
    assert after[-1] < 1.0
    assert not result.edges_kept[data.false_edge] and result.edges_kept[:-1].all()
    assert result.final_rmse_px < result.initial_rmse_px
    np.testing.assert_allclose(result.poses[0], data.drifted[0], atol=1e-9)   # node 0 is the gauge


def test_a_false_edge_is_what_breaks_an_unverified_graph():
    data = turntable_graph(nodes=40, matches=200)
    unverified = optimise_pose_graph(data.drifted, data.edges, data.K, verify=False)
    verified = optimise_pose_graph(data.drifted, data.edges, data.K)
    assert _rotation_errors(unverified.poses, data.gt).mean() > 2 * _rotation_errors(verified.poses, data.gt).mean()


def test_pypose_lm_agrees_with_the_block_solver_on_a_small_graph():
    data = turntable_graph(nodes=8, matches=40, bias_deg=0.6, false_edge=None)
    block = optimise_pose_graph(data.drifted, data.edges, data.K)
    dense = optimise_pose_graph(data.drifted, data.edges, data.K, solver="pypose", iterations=8)
    assert block.edges_kept.all()
    assert _rotation_errors(dense.poses, data.gt).mean() < 0.5 * _rotation_errors(data.drifted, data.gt).mean()
    assert np.abs(_rotation_errors(dense.poses, block.poses)).max() < 0.3


def test_bad_graphs_are_clear_errors():
    data = turntable_graph(nodes=4, matches=10, false_edge=None)
    with pytest.raises(ValueError, match="does not join"):
        optimise_pose_graph(data.drifted, [EdgeMatches(0, 7, *[a for a in (data.edges[0].src_px,
                            data.edges[0].src_depth, data.edges[0].dst_px)])], data.K)
    with pytest.raises(ValueError, match=r"\[N, 4, 4\]"):
        optimise_pose_graph(np.eye(4), data.edges, data.K)
    with pytest.raises(ValueError, match="src_px"):
        EdgeMatches(0, 1, np.zeros((3, 2)), np.zeros(2), np.zeros((3, 2)))
