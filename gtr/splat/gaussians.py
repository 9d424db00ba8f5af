"""A set of 3D Gaussians in the object frame, and its initialisation straight from one RGB-D view.

Parameters are stored the way the INRIA 3DGS code stores them (and the way ``gaussians.ply`` holds them):
means in metres, log-scales, quaternions (w, x, y, z; unnormalised), opacity logits and spherical-harmonic
colour coefficients. Only SH degree 0 is rendered; degrees 1..3 are carried (``sh_rest``) for export.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from gtr.geometry import lift

SH_C0 = 0.28209479177387814  # the degree-0 real spherical harmonic, 1 / (2 sqrt(pi))
SH_REST = 15                 # coefficients of degrees 1..3 per colour channel


def rgb_to_sh(rgb: torch.Tensor) -> torch.Tensor:
    """Degree-0 SH coefficients [..., 3] whose rendered colour is ``rgb`` (in [0, 1])."""
    return (rgb - 0.5) / SH_C0


def sh_to_rgb(sh_dc: torch.Tensor) -> torch.Tensor:
    """Rendered colour [..., 3] of degree-0 SH coefficients (clamped at 0 as in 3DGS)."""
    return torch.clamp(sh_dc * SH_C0 + 0.5, min=0.0)


@dataclass
class Gaussians:
    """N anisotropic Gaussians in the object frame (metres)."""

    means: torch.Tensor           # [N, 3] centres, object frame, metres
    log_scales: torch.Tensor      # [N, 3] log standard deviations along the local axes, log-metres
    quats: torch.Tensor           # [N, 4] local-axes rotation, (w, x, y, z), unnormalised
    opacity_logits: torch.Tensor  # [N]    logit of the peak opacity
    sh_dc: torch.Tensor           # [N, 3] degree-0 SH colour coefficients
    sh_rest: torch.Tensor         # [N, 15, 3] degree-1..3 SH coefficients (carried, not rendered)

    def __post_init__(self) -> None:
        n = self.means.shape[0]
        expected = {"means": (n, 3), "log_scales": (n, 3), "quats": (n, 4), "opacity_logits": (n,),
                    "sh_dc": (n, 3), "sh_rest": (n, SH_REST, 3)}
        for name, shape in expected.items():
            got = tuple(getattr(self, name).shape)
            if got != shape:
                raise ValueError(f"Gaussians.{name} must have shape {shape}. Got {got}")

    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def scales(self) -> torch.Tensor:
        return torch.exp(self.log_scales)

    @property
    def opacities(self) -> torch.Tensor:
        return torch.sigmoid(self.opacity_logits)

    @property
    def colours(self) -> torch.Tensor:
        return sh_to_rgb(self.sh_dc)

    def tensors(self) -> dict[str, torch.Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def map(self, fn) -> "Gaussians":
        """A new set with ``fn`` applied to every parameter tensor."""
        return Gaussians(**{name: fn(t) for name, t in self.tensors().items()})

    def detach(self) -> "Gaussians":
        return self.map(lambda t: t.detach())

    def subset(self, keep: torch.Tensor) -> "Gaussians":
        """The Gaussians selected by a boolean mask or an index tensor."""
        return self.map(lambda t: t[keep])

    def transformed(self, obj_from_src: np.ndarray) -> "Gaussians":
        """The same Gaussians expressed in another frame (a rigid 4x4 applied to means and rotations)."""
        transform = torch.as_tensor(obj_from_src, dtype=self.means.dtype)
        rotation = transform[:3, :3]
        means = self.means @ rotation.T + transform[:3, 3]
        quats = quat_multiply(matrix_to_quat(rotation)[None], self.quats)
        return Gaussians(means, self.log_scales, quats, self.opacity_logits, self.sh_dc, self.sh_rest)

    def thinned(self, voxel_m: float) -> "Gaussians":
        """One Gaussian per ``voxel_m`` cube of the object frame: the one nearest its cube's centre (in input
        order on ties); ``voxel_m`` <= 0 returns ``self``. Overlapping RGB-D views each lay the same surface
        down again; thinned, the set keeps one view's sampling density."""
        if voxel_m <= 0 or len(self) == 0:
            return self
        means = self.means.detach().cpu().numpy().astype(np.float64)
        cells = np.floor(means / voxel_m)
        off_centre = np.linalg.norm(means - (cells + 0.5) * voxel_m, axis=1)
        keys = cells.astype(np.int64)
        order = np.lexsort((off_centre, keys[:, 2], keys[:, 1], keys[:, 0]))
        sorted_keys = keys[order]
        first = np.ones(len(order), bool)
        first[1:] = np.any(sorted_keys[1:] != sorted_keys[:-1], axis=1)
        return self.subset(torch.as_tensor(np.sort(order[first])))

    @staticmethod
    def concat(parts: list["Gaussians"]) -> "Gaussians":
        if not parts:
            raise ValueError("Gaussians.concat needs at least one set")
        return Gaussians(**{f.name: torch.cat([getattr(p, f.name) for p in parts]) for f in fields(Gaussians)})

    @staticmethod
    def empty(dtype: torch.dtype = torch.float32) -> "Gaussians":
        return Gaussians(torch.zeros(0, 3, dtype=dtype), torch.zeros(0, 3, dtype=dtype),
                         torch.zeros(0, 4, dtype=dtype), torch.zeros(0, dtype=dtype),
                         torch.zeros(0, 3, dtype=dtype), torch.zeros(0, SH_REST, 3, dtype=dtype))


def quat_to_matrix(quats: torch.Tensor) -> torch.Tensor:
    """Rotation matrices [N, 3, 3] of quaternions [N, 4] (w, x, y, z; normalised here)."""
    q = quats / torch.linalg.norm(quats, dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(rotation: torch.Tensor) -> torch.Tensor:
    """Quaternion (w, x, y, z) [4] of one rotation matrix [3, 3] (Shepperd's method, w >= 0)."""
    m = rotation.detach().double().numpy()
    trace = np.trace(m)
    candidates = [trace, m[0, 0], m[1, 1], m[2, 2]]
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
        i, j, l = [(0, 1, 2), (1, 2, 0), (2, 0, 1)][k - 1]
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[l, l])
        q = np.zeros(4)
        q[0] = (m[l, j] - m[j, l]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + l] = (m[l, i] + m[i, l]) / s
    q = np.asarray(q, dtype=np.float64)
    q = q if q[0] >= 0 else -q
    return torch.as_tensor(q / np.linalg.norm(q), dtype=rotation.dtype)


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a*b of quaternions [..., 4] (w, x, y, z)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz,
                        aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw], dim=-1)


def surface_normals(u: np.ndarray, v: np.ndarray, depth_m: np.ndarray, K: np.ndarray, step_px: int = 2
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame unit normals [N, 3] (facing the camera) from depth differences, and their |cos| to the ray."""
    px = np.stack([u, v], 1).astype(np.float32)
    offsets = np.array([[step_px, 0], [-step_px, 0], [0, step_px], [0, -step_px]], np.float32)
    xyz = [lift(px + o, depth_m, K)[0] for o in offsets]
    normal = np.nan_to_num(np.cross(xyz[0] - xyz[1], xyz[2] - xyz[3]))
    centre = np.nan_to_num(lift(px, depth_m, K)[0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.where(length > 1e-12, normal / np.maximum(length, 1e-12), np.array([[0.0, 0.0, -1.0]]))
    normal = np.where((normal * centre).sum(1, keepdims=True) > 0, -normal, normal)
    cos = np.abs((normal * centre).sum(1)) / (np.linalg.norm(centre, axis=1) + 1e-12)
    return normal, cos


def _quats_z_to(normals: np.ndarray) -> np.ndarray:
    """Quaternions (w, x, y, z) [N, 4] rotating +z onto each unit normal [N, 3]."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(np.broadcast_to(z, normals.shape), normals)
    w = 1.0 + normals @ z
    q = np.concatenate([w[:, None], axis], 1)
    flipped = w < 1e-6                      # normal = -z: a half turn about x
    q[flipped] = [0.0, 1.0, 0.0, 0.0]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def init_from_rgbd(rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, K: np.ndarray,
                   ob_in_cam: np.ndarray, stride_px: int = 2, opacity: float = 0.9,
                   footprint_scale: float = 0.6, flatness: float = 1.0, min_view_cosine: float = 0.0
                   ) -> Gaussians:
    """One Gaussian per masked pixel sample of an RGB-D view, so a keyframe is a model before any fitting.

    Samples lie on a ``stride_px`` grid; each Gaussian sits at the back-projected pixel (object frame,
    via ``ob_in_cam``), has a standard deviation of ``footprint_scale`` times the sample spacing at its
    depth (stride · z / f metres) in the surface plane and ``flatness`` times that along the normal
    (1 = isotropic; normals from depth differences), and takes the pixel's colour (``rgb`` uint8
    [H, W, 3]). Samples on surfaces seen more obliquely than ``min_view_cosine`` (|cos| of normal and
    ray) are left out: their colour and depth are smeared.
    """
    if rgb.shape[:2] != depth_m.shape or mask.shape != depth_m.shape:
        raise ValueError(f"rgb, depth and mask must share [H, W]. Got {rgb.shape}, {depth_m.shape}, {mask.shape}")
    if stride_px < 1:
        raise ValueError(f"stride_px must be >= 1. Got {stride_px}")
    sample = np.zeros_like(mask, dtype=bool)
    sample[stride_px // 2::stride_px, stride_px // 2::stride_px] = True
    valid = sample & mask.astype(bool) & (depth_m > 0) & np.isfinite(depth_m)
    v, u = np.nonzero(valid)
    quats_cam = None
    if flatness != 1.0 or min_view_cosine > 0.0:
        normals, cos = surface_normals(u, v, depth_m, K)
        keep = cos >= min_view_cosine
        u, v, normals = u[keep], v[keep], normals[keep]
        quats_cam = _quats_z_to(normals)
    z = depth_m[v, u].astype(np.float64)
    focal = 0.5 * (K[0, 0] + K[1, 1])
    points_cam = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    cam_to_obj = np.linalg.inv(ob_in_cam)
    points_obj = points_cam @ cam_to_obj[:3, :3].T + cam_to_obj[:3, 3]
    sigma = footprint_scale * stride_px * z / focal
    colours = rgb[v, u].astype(np.float32) / 255.0
    n = len(z)
    f32 = torch.float32
    if quats_cam is None:
        quats = torch.zeros(n, 4, dtype=f32)
        quats[:, 0] = 1.0
    else:  # local axes in the object frame: R_obj_cam · R(z → normal)
        quats = quat_multiply(matrix_to_quat(torch.as_tensor(cam_to_obj[:3, :3]))[None],
                              torch.as_tensor(quats_cam)).to(f32)
    log_sigma = np.log(sigma)[:, None].repeat(3, 1)
    log_sigma[:, 2] += np.log(flatness)
    return Gaussians(
        means=torch.as_tensor(points_obj, dtype=f32),
        log_scales=torch.as_tensor(log_sigma, dtype=f32),
        quats=quats,
        opacity_logits=torch.full((n,), float(np.log(opacity / (1 - opacity))), dtype=f32),
        sh_dc=rgb_to_sh(torch.as_tensor(colours)),
        sh_rest=torch.zeros(n, SH_REST, 3, dtype=f32),
    )
