"""gtr.lie: exp/log round trips, the torch exponentials against scipy and numpy (and their gradients), pypose
agreement."""

import numpy as np
import pypose as pp
import pytest
import torch

from gtr.lie import angle_about, se3_exp, se3_exp_torch, se3_log, skew, so3_exp, so3_exp_torch, so3_log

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
    assert np.allclose(se3_log(se3_exp(xi)), xi, atol=1e-10)
    pose = se3_exp(xi)
    assert np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-12) and pose[3, 3] == 1.0


@pytest.mark.parametrize("xi", TANGENTS)
def test_se3_exp_is_pyposes_with_rotation_first(xi):
    ours = se3_exp(xi)
    theirs = pp.se3(torch.tensor(np.concatenate([xi[3:], xi[:3]]))).Exp().matrix().numpy()
    assert np.allclose(ours, theirs, atol=1e-10)


def test_a_rotation_about_a_line_is_one_tangent_at_any_angle():
    # θ about the line through c with direction n: ξ = (θ n, −θ n × c) moves c nowhere and turns about n
    n, c = np.array([0.0, 0.6, 0.8]), np.array([0.3, -0.2, 0.5])
    for theta in (1e-7, 0.1, 2.0, 3.0):
        motion = se3_exp(np.concatenate([theta * n, -theta * np.cross(n, c)]))
        assert np.allclose(motion[:3, :3] @ c + motion[:3, 3], c, atol=1e-12)
        assert abs(angle_about(motion[:3, :3], n) - theta) < 1e-12


def test_torch_se3_exp_matches_numpy_in_both_dtypes_and_its_gradient_is_right():
    xis = np.stack(TANGENTS)
    np.testing.assert_allclose(se3_exp_torch(torch.tensor(xis)).numpy(), np.stack([se3_exp(x) for x in xis]),
                               atol=1e-12)
    small = [x * s for x in TANGENTS[:4] for s in (1e-2, 1e-4)]  # around the float32 Taylor switch
    for x in TANGENTS + small:
        ours = se3_exp_torch(torch.tensor(x, dtype=torch.float32)).numpy()
        np.testing.assert_allclose(ours, se3_exp(x), atol=2e-6)
    assert se3_exp_torch(torch.zeros(2, 3, 6)).shape == (2, 3, 4, 4)
    for xi in (torch.tensor(xis[:3]), torch.full((1, 6), 1e-8)):
        assert torch.autograd.gradcheck(se3_exp_torch, (xi.clone().requires_grad_(True),))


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
