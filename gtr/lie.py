"""Rotations and rigid motions as small tangent vectors: the conventions gtr's solvers use, in one place.

Poses are object-in-camera 4x4 matrices T (OpenCV camera, metres): x_cam = R x_obj + t.

Tangent conventions (each solver keeps the one its Jacobians were derived for; all three are here):

=====================  =======================  ==============================  ===========================
user                   tangent                  map to a 4x4                    applied as
=====================  =======================  ==============================  ===========================
``tracking.direct``    [ω, v], ω first          :func:`decoupled_exp`           T ← E(ξ) · T (camera frame)
(Levenberg–Marquardt)  (rotation vector, rad;   (R = exp(ω), t = v: rotation     left-multiplied
                       translation, m)          and translation decoupled, not
                                                the SE(3) exponential)
``pgo.graph``          [ω, τ], ω first          :func:`so3_exp_torch` for R,    T ← T0 · [R(ω) | τ]
(pose graph, torch)                             τ added as is                   (object frame) right
``splat.pose``         pypose ``se3``: [ρ, φ],  ``pp.se3(ξ).Exp()`` = the true  T ← T0 · Exp(ξ)
(render-and-compare)   translation first        SE(3) exponential               (object frame) right
=====================  =======================  ==============================  ===========================

:func:`se3_exp` / :func:`se3_log` are the true SE(3) exponential and logarithm with gtr's ω-first order
(``se3_exp([ω, v])`` equals pypose's ``se3([v, ω]).Exp()``), for code that needs the geodesic motion.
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


def so3_exp_torch(omega: torch.Tensor) -> torch.Tensor:
    """Rodrigues for a batch: rotation matrices [..., 3, 3] of rotation vectors [..., 3], in plain torch ops
    (so that forward-mode autodiff can batch through it; pypose's LieTensor cannot be vmapped with jvp)."""
    theta2 = (omega * omega).sum(-1, keepdim=True)
    small = theta2 < _SMALL
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / torch.where(small, torch.ones_like(theta2),
                                                                                       theta2))
    x, y, z = omega.unbind(-1)
    zero = torch.zeros_like(x)
    wedge = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(omega.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=omega.dtype).expand_as(wedge)
    return eye + a[..., None] * wedge + b[..., None] * (wedge @ wedge)


def decoupled_exp(xi: np.ndarray) -> np.ndarray:
    """4x4 [exp(ω) | v] of ξ = [ω, v] (rotation vector in radians, translation in metres): rotation and
    translation decoupled — ``tracking.direct``'s update, applied on the left in the camera frame."""
    pose = np.eye(4)
    pose[:3, :3] = so3_exp(xi[:3])
    pose[:3, 3] = xi[3:]
    return pose


def decoupled_log(pose: np.ndarray) -> np.ndarray:
    """ξ = [ω, v] with ``decoupled_exp(ξ)`` = ``pose`` (4x4)."""
    return np.concatenate([so3_log(pose[:3, :3]), pose[:3, 3]])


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
