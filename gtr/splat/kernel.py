"""The compiled CPU compositing kernel (composite.c), built with the system C compiler at first use.

The shared library is cached under ``$GTR_CACHE`` (default ``~/.cache/gtr``) keyed by the source hash.
Where no compiler is found, :func:`available` is False and the rasterizer falls back to the
pure-PyTorch reference; ``GTR_NO_KERNEL=1`` forces that fallback.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from functools import lru_cache
from pathlib import Path

import torch

SOURCE = Path(__file__).with_name("composite.c")
MAX_FEATURES = 16


def _cache_dir() -> Path:
    return Path(os.environ.get("GTR_CACHE", Path.home() / ".cache" / "gtr")) / "kernels"


@lru_cache(maxsize=1)
def load() -> ctypes.CDLL | None:
    """The loaded kernel library, compiling it if needed; None when it cannot be built."""
    if os.environ.get("GTR_NO_KERNEL") == "1":
        return None
    compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        _slow_path("no C compiler found (set CC, or install gcc)")
        return None
    digest = hashlib.sha256(SOURCE.read_bytes()).hexdigest()[:16]
    target = _cache_dir() / f"composite-{digest}.so"
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
            built = Path(tmp) / target.name
            cmd = [compiler, "-O3", "-fopenmp", "-shared", "-fPIC", str(SOURCE), "-o", str(built), "-lm"]
            result = subprocess.run(cmd, capture_output=True, text=True)
            if result.returncode != 0:
                message = (result.stderr or result.stdout).strip().splitlines()
                _slow_path(f"`{' '.join(cmd)}` failed: {' | '.join(message[:3]) or f'exit {result.returncode}'}")
                return None
            os.replace(built, target)   # atomic: concurrent builders never load a half-written file
    lib = ctypes.CDLL(str(target))
    lib.composite_forward.restype = None
    lib.composite_backward.restype = None
    lib.build_pairs.restype = None
    return lib


def _slow_path(reason: str) -> None:
    """Say once per process why the kernel is missing: the fallback is 4–50x slower, not wrong."""
    logging.getLogger("gtr").warning("the compiled compositing kernel is unavailable: %s; 3DGS falls back to "
                                     "the pure-torch path (same results, 4-50x slower)", reason)


def available() -> bool:
    return load() is not None


def _ptr(t: torch.Tensor) -> ctypes.c_void_p:
    return ctypes.c_void_p(t.data_ptr())


def build_pairs(tx0: torch.Tensor, tx1: torch.Tensor, ty0: torch.Tensor, ty1: torch.Tensor, tiles_x: int,
                n_tiles: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(tile_start [n_tiles + 1], rows [P]) of Gaussians covering tile ranges [M] (inclusive), kept in order."""
    lib = load()
    ranges = [t.contiguous().long() for t in (tx0, tx1, ty0, ty1)]
    total = int(((ranges[1] - ranges[0] + 1) * (ranges[3] - ranges[2] + 1)).sum())
    tile_start = torch.empty(n_tiles + 1, dtype=torch.int64)
    rows = torch.empty(total, dtype=torch.int64)
    lib.build_pairs(*[_ptr(t) for t in ranges], ctypes.c_int64(len(ranges[0])), ctypes.c_int(tiles_x),
                    ctypes.c_int(n_tiles), _ptr(tile_start), _ptr(rows))
    return tile_start, rows


class CompositeKernel(torch.autograd.Function):
    """Composite depth-sorted Gaussians per tile into a [height, width, F] image (float32, CPU).

    mean2d [M, 2], conic [M, 3], opacity [M], radius [M], features [M, F]; rows [P] / tile_start
    [n_tiles + 1] (int64) list each tile's Gaussians near to far. ``layout`` = (tiles_x, tiles_y, tile,
    x0, y0, width, height). Gradients flow to mean2d, conic, opacity and features.
    """

    @staticmethod
    def forward(ctx, mean2d, conic, opacity, radius, features, rows, tile_start, layout):
        lib = load()
        tiles_x, tiles_y, tile, x0, y0, width, height = layout
        n_features = features.shape[1]
        if n_features > MAX_FEATURES:
            raise ValueError(f"at most {MAX_FEATURES} features per Gaussian. Got {n_features}")
        tensors = [t.detach().contiguous().float() for t in (mean2d, conic, opacity, radius, features)]
        rows = rows.contiguous().long()
        tile_start = tile_start.contiguous().long()
        image = torch.empty(height, width, n_features, dtype=torch.float32)
        final_t = torch.empty(height, width, dtype=torch.float32)
        last = torch.empty(height, width, dtype=torch.int64)
        threads = torch.get_num_threads()
        lib.composite_forward(*[_ptr(t) for t in tensors], ctypes.c_int(n_features), _ptr(rows), _ptr(tile_start),
                              ctypes.c_int(tiles_x), ctypes.c_int(tiles_y), ctypes.c_int(tile), ctypes.c_int(x0),
                              ctypes.c_int(y0), ctypes.c_int(width), ctypes.c_int(height), _ptr(image),
                              _ptr(final_t), _ptr(last), ctypes.c_int(threads))
        ctx.save_for_backward(*tensors, rows, tile_start, final_t, last)
        ctx.layout = layout
        return image

    @staticmethod
    def backward(ctx, grad_image):
        lib = load()
        mean2d, conic, opacity, radius, features, rows, tile_start, final_t, last = ctx.saved_tensors
        tiles_x, tiles_y, tile, x0, y0, width, height = ctx.layout
        grad_image = grad_image.contiguous().float()
        m, n_features = features.shape
        grads = [torch.empty_like(mean2d), torch.empty_like(conic), torch.empty_like(opacity),
                 torch.empty_like(features)]
        lib.composite_backward(_ptr(mean2d), _ptr(conic), _ptr(opacity), _ptr(radius), _ptr(features),
                               ctypes.c_int(n_features), _ptr(rows), _ptr(tile_start), ctypes.c_int(tiles_x),
                               ctypes.c_int(tiles_y), ctypes.c_int(tile), ctypes.c_int(x0), ctypes.c_int(y0),
                               ctypes.c_int(width), ctypes.c_int(height), _ptr(grad_image), _ptr(final_t),
                               _ptr(last), ctypes.c_int64(m), *[_ptr(g) for g in grads],
                               ctypes.c_int(torch.get_num_threads()))
        return grads[0], grads[1], grads[2], None, grads[3], None, None, None
