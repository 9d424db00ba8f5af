"""Synthetic benchmark sequences in the input layout (README "Input: a sequence folder"), with GT poses and GT mesh."""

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
from gtr.synth.render import Lighting, RaycastRenderer, Wall, default_intrinsics
from gtr.synth.scene import OCCLUDERS, HandOccluder, draw_lighting, support_table
from gtr.synth.trajectory import TurntableTrajectory
from gtr.synth.variants import make_random_object

NOISE_MODELS = ("none", "real")
VARIETIES = ("classic", "random")
# Renderer versions of the randomised scenes, written to synth.json; the bench regenerates a cached
# sequence whose version differs. 1: shading normals interpolated over the mesh's own triangles;
# 2 (session 19): long triangles cut to RANDOM_SHADING_EDGE_SHARE of the diagonal first.
RENDERER_VERSION = 2
RANDOM_SHADING_EDGE_SHARE = 0.02


@dataclass
class SynthSpec:
    """What to generate. ``object`` is a class name (box, can, bottle, spray, drill, dino) or ycb:NAME.

    ``variety``: ``classic`` = the fixed per-class object, print and scene (wall only, one light, no
    shadows); ``random`` = shape, print family, material, light, ambient share, wall and a support table
    with cast shadows all drawn from ``seed``. ``occluder``: ``none`` or ``hand`` (a hand sweeping in
    front of the object; the masks exclude it, ``masks_occluder/`` holds its visible pixels).
    """

    object: str = "box"
    frames: int = 120
    seed: int = 0
    noise: str = "none"
    width: int = 640
    height: int = 480
    ycb_dir: str | None = None
    variety: str = "classic"
    occluder: str = "none"
    trajectory: TurntableTrajectory = field(default_factory=TurntableTrajectory)

    def __post_init__(self) -> None:
        if self.noise not in NOISE_MODELS:
            raise ValueError(f"noise must be one of {NOISE_MODELS}, got {self.noise!r}")
        if self.variety not in VARIETIES:
            raise ValueError(f"variety must be one of {VARIETIES}, got {self.variety!r}")
        if self.occluder not in OCCLUDERS:
            raise ValueError(f"occluder must be one of {OCCLUDERS}, got {self.occluder!r}")
        if self.frames < 2:
            raise ValueError(f"frames must be at least 2, got {self.frames}")
        if isinstance(self.trajectory, dict):
            self.trajectory = TurntableTrajectory(**self.trajectory)


@dataclass
class Scene:
    """What ``generate_sequence`` renders: the object, its poses (object-in-camera 4x4 per frame), the
    intrinsics, the light, the optional table and occluder, and the renderer that holds them."""
    obj: object
    poses: np.ndarray
    K: np.ndarray
    lighting: Lighting
    table: object | None
    occluder: HandOccluder | None
    renderer: RaycastRenderer
    shading_edge_share: float


def build_scene(spec: SynthSpec) -> Scene:
    """The scene of ``spec``, drawn from its seed exactly as ``generate_sequence`` draws it."""
    K = default_intrinsics(spec.width, spec.height)
    poses = spec.trajectory.poses(spec.frames)
    scene_rng = np.random.default_rng([spec.seed, 104729])
    table, occluder, lighting = None, None, Lighting()
    if spec.variety == "random":
        # The cylinder angle (turns, as tx.cylindrical_uv) of the side that faces the camera at frame 0.
        towards_camera = -poses[0][:3, :3].T @ poses[0][:3, 3]
        facing_u = float(np.arctan2(towards_camera[1], towards_camera[0]) / (2 * np.pi) + 0.5)
        obj = make_random_object(spec.object, seed=spec.seed, ycb_dir=spec.ycb_dir,
                                 footprint_m=spec.trajectory.distance_m / K[0, 0], facing_u=facing_u)
        lighting = draw_lighting(scene_rng)
        wall = Wall(scene_rng, distance_m=float(scene_rng.uniform(0.9, 1.4)))
        table = support_table(scene_rng, obj.mesh, poses, spec.trajectory.table_in_cam()[:, 2])
    else:
        obj = make_object(spec.object, seed=spec.seed, ycb_dir=spec.ycb_dir)
        wall = Wall(np.random.default_rng(spec.seed + 1))
    if spec.occluder == "hand":
        occluder = HandOccluder(scene_rng, poses, float(np.linalg.norm(obj.mesh.extents)) / 2)
    # The randomised scenes cut long triangles before shading (no facet-bound shadow band on a can's side,
    # session 19); the classic scenes keep the shading that issues 3-6 measured on.
    shading_edge_share = RANDOM_SHADING_EDGE_SHARE if spec.variety == "random" else 0.0
    renderer = RaycastRenderer(obj, K, spec.width, spec.height, wall, lighting, table=table, occluder=occluder,
                               shading_edge_share=shading_edge_share)
    return Scene(obj, poses, K, lighting, table, occluder, renderer, shading_edge_share)


def generate_sequence(spec: SynthSpec, out_dir: str | Path, progress: bool = True) -> Path:
    """Render ``spec`` into ``out_dir`` (rgb/, depth/, masks/, cam_K.txt, annotated_poses/, gt_mesh.ply)."""
    out_dir = Path(out_dir)
    start = time.perf_counter()
    scene = build_scene(spec)
    obj, poses, K, lighting, table, occluder, renderer = (scene.obj, scene.poses, scene.K, scene.lighting,
                                                          scene.table, scene.occluder, scene.renderer)
    shading_edge_share = scene.shading_edge_share
    noise_rng = np.random.default_rng(spec.seed + 2)
    writer = SequenceWriter(out_dir, K)
    occluded = []
    for index in tqdm(range(spec.frames), desc=f"synth {spec.object}", disable=not progress, leave=False):
        frame = renderer.render(poses[index], index)
        rgb, depth, mask = frame.rgb, frame.depth, frame.mask
        if occluder is not None:
            writer.write_occluder_mask(frame_name(index), frame.occluder)
            occluded.append(_occluded_share(renderer, poses[index], mask))
        if spec.noise == "real":
            rgb = noisy_rgb(rgb, noise_rng)
            depth = noisy_depth(depth, noise_rng)
            # Frame 0's mask stays exact-ish (a user draws it); later masks jitter like a segmenter's.
            if index > 0:
                writer.write_true_mask(frame_name(index), mask)
                mask = jitter_mask(mask, noise_rng)
        writer.write(frame_name(index), (rgb * 255.0 + 0.5).astype(np.uint8), to_depth_mm(depth), mask, poses[index])
    mesh = obj.mesh.copy()
    mesh.visual.vertex_colors = obj.vertex_colours()
    mesh.export(out_dir / "gt_mesh.ply")
    info = {
        "generator": "gtr.synth",
        "spec": {k: v for k, v in asdict(spec).items() if k != "trajectory"},
        "trajectory": asdict(spec.trajectory),
        "object": {"appearance": obj.appearance, "geometry": obj.geometry, "axis_symmetric": obj.axis_symmetric,
                   "extents_m": [float(e) for e in obj.mesh.extents], "faces": int(len(obj.mesh.faces)),
                   "print": obj.print_family, "specular": obj.specular, "shape": obj.shape},
        "renderer": {"version": RENDERER_VERSION if spec.variety == "random" else 1,
                     "shading_edge_share": shading_edge_share},
        "scene": {"towards_light": list(lighting.towards_light), "ambient": lighting.ambient,
                  "diffuse": lighting.diffuse, "shadows": lighting.shadows, "table": table is not None,
                  "occluder": spec.occluder,
                  "occluded_share": {"max": float(np.max(occluded)), "mean": float(np.mean(occluded))}
                  if occluded else None},
        "seconds": round(time.perf_counter() - start, 3),
    }
    (out_dir / "synth.json").write_text(json.dumps(info, indent=2))
    return out_dir


def _occluded_share(renderer: RaycastRenderer, ob_in_cam: np.ndarray, visible: np.ndarray) -> float:
    """Share of the object's silhouette that the occluder hides in this frame."""
    rect = renderer.caster.rectangle(ob_in_cam, renderer.K, renderer.width, renderer.height)
    if rect is None:
        return 0.0
    u0, v0, u1, v1 = rect
    t_hit, _, _ = renderer.caster.cast(ob_in_cam, renderer.rays_cam[v0:v1, u0:u1].reshape(-1, 3))
    silhouette = int(np.isfinite(t_hit).sum())
    return 1.0 - float(visible.sum()) / silhouette if silhouette else 0.0
