"""Benchmark: the textured mesh re-rendered at the keyframes it was baked from (`gtr.recon.texture`, issue 19).

    .venv/bin/python benchmarks/bench_texture.py [--objects box can ...] [--run RUN_FOLDER ...]

For every class of the generator (``variety=classic`` by default — the demo's setting; ``--variety random
--seed N`` for a randomised object with prints prefiltered to the pixel footprint, a table, cast shadows and
gloss —, noise-free, 120 frames, 640x480): gtr tracks the sequence with its defaults, the keyframes are TSDF-fused (the keyframe-TSDF route)
and the mesh is textured (UV atlas, texture baked from the keyframes). Each keyframe is then rendered from
the texture at its pose and compared with its RGB on its mask (PSNR, dB; median and worst keyframe):
- *albedo, lit*: the default texture (the albedo under the fitted camera-fixed light), rendered under
  that light;
- *as seen*: the texture baked without de-lighting (``delight=false``), rendered unlit;
- *GT bound*: the same baking from the GT mesh and GT poses (albedo, lit) — what the baking itself reaches.
The light's angle to the generator's and the ambient share it found are printed beside.
``--run``: score finished run folders instead (their ``textured_mesh.obj`` at their keyframes, under the
light re-fitted from the keyframes).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gtr.io.sequence import open_sequence  # noqa: E402
from gtr.recon.texture import (UNLIT, TextureConfig, TexturedMesh, bake_texture, masked_psnr,  # noqa: E402
                               render_textured)
from gtr.recon.tsdf import TsdfConfig, fuse_tsdf  # noqa: E402
from gtr.synth.generate import SynthSpec, generate_sequence  # noqa: E402
from workflows.heldout import composed_config, track_sequence  # noqa: E402

CLASSES = ("box", "can", "bottle", "spray", "drill", "dino")


def psnrs(textured: TexturedMesh, frames: list, K: np.ndarray, lit: bool) -> np.ndarray:
    light = textured.light if lit else None
    return np.array([masked_psnr(render_textured(textured, K, pose, depth.shape, light)[0], rgb, mask)
                     for rgb, depth, mask, pose in frames])


def light_error(textured: TexturedMesh, scene: dict) -> str:
    if textured.light is None or textured.light is UNLIT:
        return "none fitted"
    truth = np.asarray(scene["towards_light"], float)
    truth /= np.linalg.norm(truth)
    angle = np.degrees(np.arccos(np.clip(textured.light.towards_light @ truth, -1, 1)))
    share = scene["ambient"] / (scene["ambient"] + scene["diffuse"])
    return f"{angle:.1f}° / {textured.light.ambient:.2f} (true {share:.2f})"


def cell(values: np.ndarray) -> str:
    return f"{np.median(values):.2f} / {values.min():.2f}"


def bench_class(name: str, work: Path, config: TextureConfig, variety: str, seed: int) -> str:
    seq_dir = work / f"{name}_{variety}_s{seed}"
    if not (seq_dir / "synth.json").is_file():
        generate_sequence(SynthSpec(object=name, frames=120, variety=variety, seed=seed), seq_dir, progress=False)
    seq = open_sequence(seq_dir, check_images=False)
    scene = json.loads((seq_dir / "synth.json").read_text())["scene"]
    tracked = track_sequence(seq, composed_config([]))
    keyframes = tracked["keyframes"]
    frames = [(seq.rgb(i), seq.depth_m(i), tracked["masks"][i], tracked["poses"][i]) for i in keyframes]
    mesh = fuse_tsdf(frames, seq.K, TsdfConfig())
    mark = time.perf_counter()
    textured = bake_texture(mesh, frames, seq.K, config)
    seconds = time.perf_counter() - mark
    as_seen = bake_texture(mesh, frames, seq.K, TextureConfig(**{**config.__dict__, "delight": False}))
    gt_poses = seq.gt_poses()
    gt_frames = [(seq.rgb(i), seq.depth_m(i), seq.mask(i), gt_poses[i]) for i in keyframes]
    gt = trimesh.load(seq_dir / "gt_mesh.ply", force="mesh")
    gt = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(gt.vertices, gt.faces, 0.004))
    bound = bake_texture(gt, gt_frames, seq.K, config)
    return (f"| {name} ({variety}, seed {seed}) | {len(keyframes)} | {cell(psnrs(textured, frames, seq.K, True))} | "
            f"{cell(psnrs(as_seen, frames, seq.K, False))} | {cell(psnrs(bound, gt_frames, seq.K, True))} | "
            f"{light_error(textured, scene)} | {textured.seen:.3f} | {seconds:.1f} |")


def bench_run(run: Path, config: TextureConfig) -> str:
    from storage.store import RunStore

    store = RunStore.open(run / "run.zarr", mode="r")
    frames = []
    for index in store.keyframes():
        result = store.result(int(index))
        frames.append((store.rgb(int(index)), store.depth_m(int(index)), result.mask, result.ob_in_cam))
    loaded = trimesh.load(run / "textured_mesh.obj", force="mesh", process=False)
    faces = np.asarray(loaded.faces)
    textured = TexturedMesh(np.asarray(loaded.vertices), faces, np.asarray(loaded.visual.uv)[faces],
                            np.asarray(loaded.visual.material.image.convert("RGB")), 1.0)
    # The light is not stored in the OBJ: fitted again on the run's mesh and keyframes (the same fit).
    textured.light = bake_texture(trimesh.load(run / "mesh.ply", force="mesh"), frames, store.K, config).light
    return f"| {run} | {len(frames)} | {cell(psnrs(textured, frames, store.K, True))} | {textured.light} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="+", default=list(CLASSES))
    parser.add_argument("--run", nargs="*", type=Path, default=[])
    parser.add_argument("--work", type=Path, default=Path("runs/bench_texture"))
    parser.add_argument("--size-px", type=int, default=1024)
    parser.add_argument("--variety", default="classic", choices=("classic", "random"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    config = TextureConfig(size_px=args.size_px)
    if args.run:
        print("\n| run | keyframes | PSNR dB albedo, lit: median / worst | light |\n|---|---|---|---|")
        for run in args.run:
            print(bench_run(run, config), flush=True)
        return
    args.work.mkdir(parents=True, exist_ok=True)
    print("\n| class | keyframes | PSNR dB albedo, lit: median / worst | as seen, unlit | GT mesh + GT poses, lit "
          "| light: angle to truth / ambient share | texels seen | bake s |\n|---|---|---|---|---|---|---|---|")
    for name in args.objects:
        print(bench_class(name, args.work, config, args.variety, args.seed), flush=True)


if __name__ == "__main__":
    main()
