"""gtr.lie: exp/log round trips, the torch Rodrigues against scipy (and its gradients), pypose agreement."""

import numpy as np
import pypose as pp
import pytest
import torch

from gtr.lie import (angle_about, decoupled_exp, decoupled_log, se3_exp, se3_log, skew, so3_exp, so3_exp_torch, so3_log)

RNG = np.random.default_rng(7)
TANGENTS = [RNG.normal(size=6) * [1.0, 1.0, 1.0, 0.1, 0.1, 0.1] for _ in range(20)] + \
    [np.array([1e-9, -2e-9, 3e-9, 0.01, 0.0, -0.02]), np.array([0.0, 0.0, 3.0, 0.1, 0.2, 0.3])]


def test_skew_is_the_cross_product():
    a, b = RNG.normal(size=3), RNG.normal(size=3)
    assert np.allclose(skew(a) @ b, np.cross(a, b), atol=1e-15)
    assert skew(RNG.normal(size=(4, 5, 3))).shape == (4, 5, 3, 3)


@pytest.mark.parametrize("xi", TANGENTS)
def test_exp_log_round_trips(xi):
    assert np.allclose(so3_log(so3_exp(xi[:3])), xi[:3], atol=1e-12)
    assert np.allclose(decoupled_log(decoupled_exp(xi)), xi, atol=1e-12)
    assert np.allclose(se3_log(se3_exp(xi)), xi, atol=1e-10)
    pose = se3_exp(xi)
    assert np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-12) and pose[3, 3] == 1.0


@pytest.mark.parametrize("xi", TANGENTS)
def test_se3_exp_is_pyposes_with_rotation_first(xi):
    ours = se3_exp(xi)
    theirs = pp.se3(torch.tensor(np.concatenate([xi[3:], xi[:3]]))).Exp().matrix().numpy()
    assert np.allclose(ours, theirs, atol=1e-10)


def test_se3_exp_of_a_pure_spin_turns_about_the_origin_and_decoupled_exp_does_not_move_the_point():
    # a quarter turn about z with v = (1, 0, 0): the geodesic moves along an arc, decoupled adds v as is
    xi = np.array([0.0, 0.0, np.pi / 2, 1.0, 0.0, 0.0])
    assert np.allclose(se3_exp(xi)[:3, 3], [2 / np.pi, 2 / np.pi, 0.0], atol=1e-12)
    assert np.allclose(decoupled_exp(xi)[:3, 3], [1.0, 0.0, 0.0])


def test_torch_rodrigues_matches_scipy_in_both_branches_and_its_gradient_is_right():
    omegas = np.stack([xi[:3] for xi in TANGENTS])
    ours = so3_exp_torch(torch.tensor(omegas)).numpy()
    assert np.allclose(ours, np.stack([so3_exp(o) for o in omegas]), atol=1e-12)
    batch = torch.tensor(RNG.normal(size=(2, 3, 3)))
    assert so3_exp_torch(batch).shape == (2, 3, 3, 3)
    for omega in (torch.tensor(RNG.normal(size=(3, 3))), torch.full((1, 3), 1e-8)):
        assert torch.autograd.gradcheck(so3_exp_torch, (omega.clone().requires_grad_(True),))


def test_angle_about_is_the_signed_turn_about_a_direction():
    direction = np.array([0.0, 0.6, 0.8])
    turn = so3_exp(0.3 * direction)
    assert abs(angle_about(turn, direction) - 0.3) < 1e-12 and abs(angle_about(turn.T, direction) + 0.3) < 1e-12
    assert abs(angle_about(turn, np.array([1.0, 0.0, 0.0]))) < 1e-12
