"""gaussians.ply in the standard INRIA 3DGS layout (binary little-endian, one vertex per Gaussian).

Properties, all float32, in this order: x, y, z, nx, ny, nz, f_dc_0..2, f_rest_0..44, opacity (logit),
scale_0..2 (log), rot_0..3 (w, x, y, z). f_rest is channel-major, as the INRIA code writes it
(all 15 coefficients of red, then green, then blue). Opens in common 3DGS viewers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from gtr.splat.gaussians import SH_REST, Gaussians

PROPERTIES = (["x", "y", "z", "nx", "ny", "nz"] + [f"f_dc_{i}" for i in range(3)]
              + [f"f_rest_{i}" for i in range(3 * SH_REST)] + ["opacity"]
              + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)])


def write_gaussians_ply(path: str | Path, gaussians: Gaussians) -> Path:
    """Write ``gaussians`` (object frame, metres) to ``path``; returns the path."""
    g = gaussians.detach().map(lambda t: t.float().cpu())
    n = len(g)
    columns = [g.means.numpy(), np.zeros((n, 3), np.float32), g.sh_dc.numpy(),
               g.sh_rest.transpose(1, 2).reshape(n, 3 * SH_REST).numpy(), g.opacity_logits[:, None].numpy(),
               g.log_scales.numpy(), g.quats.numpy()]
    data = np.ascontiguousarray(np.concatenate(columns, axis=1), dtype="<f4")
    header = "\n".join(["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
                       + [f"property float {name}" for name in PROPERTIES] + ["end_header"]) + "\n"
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".ply.tmp")
    with open(tmp, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(data.tobytes())
    tmp.replace(path)
    return path


def read_gaussians_ply(path: str | Path) -> Gaussians:
    """Read a gaussians.ply in the INRIA layout (extra properties are ignored; missing f_rest is zero)."""
    path = Path(path)
    with open(path, "rb") as fh:
        if fh.readline().strip() != b"ply":
            raise ValueError(f"{path}: not a PLY file")
        count, names, fmt = None, [], None
        while True:
            line = fh.readline()
            if not line:
                raise ValueError(f"{path}: PLY header has no end_header")
            words = line.decode("ascii", "replace").split()
            if not words:
                continue
            if words[0] == "format":
                fmt = words[1]
            elif words[:2] == ["element", "vertex"]:
                count = int(words[2])
            elif words[0] == "element" and count is not None:
                raise ValueError(f"{path}: only a single vertex element is supported")
            elif words[0] == "property":
                if words[1] != "float":
                    raise ValueError(f"{path}: property {words[-1]} is {words[1]}, expected float")
                names.append(words[2])
            elif words[0] == "end_header":
                break
        if fmt != "binary_little_endian" or count is None:
            raise ValueError(f"{path}: expected a binary_little_endian PLY with a vertex element")
        body = fh.read(4 * count * len(names))
    if len(body) != 4 * count * len(names):
        raise ValueError(f"{path}: truncated ({len(body)} of {4 * count * len(names)} bytes of vertex data)")
    raw = np.frombuffer(body, dtype="<f4")
    table = raw.reshape(count, len(names))
    column = {name: i for i, name in enumerate(names)}
    required = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
                "rot_0", "rot_1", "rot_2", "rot_3"]
    missing = [name for name in required if name not in column]
    if missing:
        raise ValueError(f"{path}: missing properties {', '.join(missing)}")

    def take(*keys: str) -> torch.Tensor:
        return torch.from_numpy(np.stack([table[:, column[k]] for k in keys], axis=1).copy())

    rest = np.zeros((count, 3 * SH_REST), np.float32)
    for i in range(3 * SH_REST):
        if f"f_rest_{i}" in column:
            rest[:, i] = table[:, column[f"f_rest_{i}"]]
    return Gaussians(
        means=take("x", "y", "z"), log_scales=take("scale_0", "scale_1", "scale_2"),
        quats=take("rot_0", "rot_1", "rot_2", "rot_3"), opacity_logits=take("opacity")[:, 0],
        sh_dc=take("f_dc_0", "f_dc_1", "f_dc_2"),
        sh_rest=torch.from_numpy(rest.reshape(count, 3, SH_REST)).transpose(1, 2).contiguous(),
    )
