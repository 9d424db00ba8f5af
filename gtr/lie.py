"""Rotations and rigid motions as small tangent vectors: the one convention gtr's solvers use.

Poses are object-in-camera 4x4 matrices T (OpenCV camera, metres): x_cam = R x_obj + t.

One tangent, one exponential: ξ = [ω, v], rotation first (rotation vector in radians, translation in
metres), mapped to a rigid motion by the SE(3) exponential :func:`se3_exp` (numpy) / :func:`se3_exp_torch`
(torch, plain ops so that forward-mode autodiff batches through it). It equals pypose's
``se3([v, ω]).Exp()`` (pypose puts the translation first). Where the step is applied depends on the frame
its Jacobians are written in:

=====================  ===============================  ========================================
user                   applied as                       frame
=====================  ===============================  ========================================
``tracking.direct``    T ← Exp(ξ) · T   (left)          camera: ω turns about the camera origin
(Levenberg–Marquardt)
``pgo.graph``          T_k ← T0_k · Exp(ξ_k)   (right)  object: ω turns about the object origin
(pose graph, torch)
``splat.pose``         T ← T0 · Exp(ξ)   (right)        object
(render-and-compare)
=====================  ===============================  ========================================

A rotation by θ about the line through the point c with direction n is exactly ξ = (θ n, −θ n × c), at
any angle, in the frame of the side it is applied on.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

_SMALL = 1e-12  # θ² below this: Taylor branches


def skew(v: np.ndarray) -> np.ndarray:
    """[v]× for v [..., 3]: the matrices [..., 3, 3] with [v]× p = v × p."""
    v = np.asarray(v, np.float64)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    return np.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(v.shape[:-1] + (3, 3))


def so3_exp(omega: np.ndarray) -> np.ndarray:
    """Rotation matrix [3, 3] of the rotation vector ``omega`` [3] (radians)."""
    return Rotation.from_rotvec(np.asarray(omega, np.float64)).as_matrix()


def so3_log(rotation: np.ndarray) -> np.ndarray:
    """Rotation vector [3] (radians, |ω| ≤ π) of the rotation matrix [3, 3]."""
    return Rotation.from_matrix(np.asarray(rotation, np.float64)).as_rotvec()


def angle_about(rotation: np.ndarray, direction: np.ndarray) -> float:
    """The part of ``rotation`` [3, 3] about the unit ``direction`` (radians, signed): its rotation
    vector's component along it."""
    return float(so3_log(rotation) @ direction)


def _exp_coefficients_torch(omega: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """(a, b, c, W = [ω]×) with exp(W) = I + a W + b W² and SE(3)'s V = I + b W + c W² (θ = |ω|):
    a = sin θ / θ, b = (1 − cos θ) / θ², c = (θ − sin θ) / θ³, their Taylor series near 0 (where the
    closed forms cancel; the switch is at θ² = 1e-12 in float64, 1e-6 in float32)."""
    theta2 = (omega * omega).sum(-1, keepdim=True)
    small = theta2 < (_SMALL if omega.dtype == torch.float64 else 1e-6)
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    theta = torch.sqrt(safe2)
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / safe2)
    c = torch.where(small, 1 / 6 - theta2 / 120, (theta - torch.sin(theta)) / (safe2 * theta))
    x, y, z = omega.unbind(-1)
    zero = torch.zeros_like(x)
    wedge = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(omega.shape[:-1] + (3, 3))
    return a[..., None], b[..., None], c[..., None], wedge


def so3_exp_torch(omega: torch.Tensor) -> torch.Tensor:
    """Rodrigues for a batch: rotation matrices [..., 3, 3] of rotation vectors [..., 3], in plain torch ops
    (so that forward-mode autodiff can batch through it; pypose's LieTensor cannot be vmapped with jvp)."""
    a, b, _, wedge = _exp_coefficients_torch(omega)
    eye = torch.eye(3, dtype=omega.dtype).expand_as(wedge)
    return eye + a * wedge + b * (wedge @ wedge)


def se3_exp_torch(xi: torch.Tensor) -> torch.Tensor:
    """The SE(3) exponential for a batch: 4x4 matrices [..., 4, 4] of ξ = [ω, v] [..., 6] (ω first;
    radians, metres) in plain torch ops — :func:`se3_exp` in torch."""
    a, b, c, wedge = _exp_coefficients_torch(xi[..., :3])
    eye = torch.eye(3, dtype=xi.dtype).expand_as(wedge)
    square = wedge @ wedge
    rotation = eye + a * wedge + b * square
    translation = (eye + b * wedge + c * square) @ xi[..., 3:, None]
    bottom = torch.zeros(xi.shape[:-1] + (1, 4), dtype=xi.dtype)
    bottom[..., 0, 3] = 1.0
    return torch.cat([torch.cat([rotation, translation], -1), bottom], -2)


def _left_jacobian(omega: np.ndarray) -> np.ndarray:
    """SO(3)'s left Jacobian J(ω) [3, 3]: SE(3)'s exponential has translation J(ω) v."""
    theta2 = float(omega @ omega)
    wedge = skew(omega)
    if theta2 < _SMALL:
        return np.eye(3) + 0.5 * wedge + wedge @ wedge / 6.0
    theta = np.sqrt(theta2)
    return (np.eye(3) + (1 - np.cos(theta)) / theta2 * wedge
            + (theta - np.sin(theta)) / (theta2 * theta) * wedge @ wedge)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """The SE(3) exponential of ξ = [ω, v] (ω first; radians, metres): 4x4 [exp(ω) | J(ω) v]."""
    xi = np.asarray(xi, np.float64)
    pose = np.eye(4)
    pose[:3, :3] = so3_exp(xi[:3])
    pose[:3, 3] = _left_jacobian(xi[:3]) @ xi[3:]
    return pose


def se3_log(pose: np.ndarray) -> np.ndarray:
    """ξ = [ω, v] with ``se3_exp(ξ)`` = ``pose`` (4x4, rotation angle below π)."""
    omega = so3_log(pose[:3, :3])
    return np.concatenate([omega, np.linalg.solve(_left_jacobian(omega), pose[:3, 3])])
