"""Synthetic benchmark sequences in the input layout (DESIGN §2), with GT poses and GT mesh."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gtr.io.writer import SequenceWriter, frame_name
from gtr.synth.noise import jitter_mask, noisy_depth, noisy_rgb, to_depth_mm
from gtr.synth.objects import make_object
from gtr.synth.render import RaycastRenderer, Wall, default_intrinsics
from gtr.synth.trajectory import TurntableTrajectory

NOISE_MODELS = ("none", "real")


@dataclass
class SynthSpec:
    """What to generate. ``object`` is a class name (box, can, bottle, spray, drill, dino) or ycb:NAME."""

    object: str = "box"
    frames: int = 120
    seed: int = 0
    noise: str = "none"
    width: int = 640
    height: int = 480
    ycb_dir: str | None = None
    trajectory: TurntableTrajectory = field(default_factory=TurntableTrajectory)

    def __post_init__(self) -> None:
        if self.noise not in NOISE_MODELS:
            raise ValueError(f"noise must be one of {NOISE_MODELS}, got {self.noise!r}")
        if self.frames < 2:
            raise ValueError(f"frames must be at least 2, got {self.frames}")
        if isinstance(self.trajectory, dict):
            self.trajectory = TurntableTrajectory(**self.trajectory)


def generate_sequence(spec: SynthSpec, out_dir: str | Path, progress: bool = True) -> Path:
    """Render ``spec`` into ``out_dir`` (rgb/, depth/, masks/, cam_K.txt, annotated_poses/, gt_mesh.ply)."""
    out_dir = Path(out_dir)
    start = time.perf_counter()
    obj = make_object(spec.object, seed=spec.seed, ycb_dir=spec.ycb_dir)
    K = default_intrinsics(spec.width, spec.height)
    wall = Wall(np.random.default_rng(spec.seed + 1))
    renderer = RaycastRenderer(obj, K, spec.width, spec.height, wall)
    poses = spec.trajectory.poses(spec.frames)
    noise_rng = np.random.default_rng(spec.seed + 2)
    writer = SequenceWriter(out_dir, K)
    for index in tqdm(range(spec.frames), desc=f"synth {spec.object}", disable=not progress, leave=False):
        frame = renderer.render(poses[index])
        rgb, depth, mask = frame.rgb, frame.depth, frame.mask
        if spec.noise == "real":
            rgb = noisy_rgb(rgb, noise_rng)
            depth = noisy_depth(depth, noise_rng)
            # Frame 0's mask stays exact-ish (a user draws it); later masks jitter like a segmenter's.
            mask = jitter_mask(mask, noise_rng) if index > 0 else mask
        writer.write(frame_name(index), (rgb * 255.0 + 0.5).astype(np.uint8), to_depth_mm(depth), mask, poses[index])
    mesh = obj.mesh.copy()
    mesh.visual.vertex_colors = obj.vertex_colours()
    mesh.export(out_dir / "gt_mesh.ply")
    info = {
        "generator": "gtr.synth",
        "spec": {k: v for k, v in asdict(spec).items() if k != "trajectory"},
        "trajectory": asdict(spec.trajectory),
        "object": {"appearance": obj.appearance, "geometry": obj.geometry, "axis_symmetric": obj.axis_symmetric,
                   "extents_m": [float(e) for e in obj.mesh.extents], "faces": int(len(obj.mesh.faces))},
        "seconds": round(time.perf_counter() - start, 3),
    }
    (out_dir / "synth.json").write_text(json.dumps(info, indent=2))
    return out_dir
