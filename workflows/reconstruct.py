"""Offline reconstruction as resumable Ray tasks (README "Offline reconstruction"): fit 3DGS on all keyframes ->
render RGB-D from the icosphere views -> TSDF fusion -> mesh.ply; or the direct keyframe TSDF; then the
mesh UV-atlased and textured from the keyframes -> textured_mesh.obj/.mtl/.png.

Each task reads its inputs from, and writes its outputs to, the store / run folder, and the driver marks
a stage done in the store only after its output exists; running again skips finished stages, and Ray
retries a failed task (``ray.remote.max_retries``) without touching the finished ones.
"""

from __future__ import annotations

import hashlib
import logging
import time
from pathlib import Path

import cv2
import numpy as np

from gtr.recon.gaussian_mesh import GaussianReconConfig, fit_keyframe_gaussians, gaussian_mesh_inputs
from gtr.recon.texture import UNLIT, TextureConfig, bake_texture, write_textured_obj
from gtr.recon.tsdf import TsdfConfig, fuse_tsdf
from gtr.splat.ply import read_gaussians_ply, write_gaussians_ply
from gtr.errors import GtrError, Problem
from storage.store import RunStore, changed_keys
from workflows.runtime import offline_options, remote_options, run_stage

log = logging.getLogger("gtr")
METHODS = ("keyframe_tsdf", "gs_tsdf")
TEXTURED_MESH = "textured_mesh.obj"   # + .mtl and .png beside it (recon.texture)


def _peak_rss_mb() -> int:
    """Peak resident memory of this (worker) process in MiB."""
    import resource
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)


def _keyframes(store: RunStore) -> list:
    frames = []
    for index in store.keyframes():
        mask, ob_in_cam = store.mask_and_pose(int(index))
        frames.append((store.rgb(int(index)), store.depth_m(int(index)), mask, ob_in_cam))
    return frames


def gs_fit_stage(store_path: str, ply_path: str, config: dict, progress: bool) -> dict:
    """Fit Gaussians on every keyframe with its final pose -> ``gaussians.ply`` (object frame)."""
    store = RunStore.open(store_path, mode="r")
    gaussians = fit_keyframe_gaussians(_keyframes(store), store.K, GaussianReconConfig(**config), progress)
    write_gaussians_ply(ply_path, gaussians)
    return {"gaussians": len(gaussians), "peak_rss_mb": _peak_rss_mb()}


def gs_views_stage(store_path: str, ply_path: str, config: dict, progress: bool) -> dict:
    """Render RGB-D from the icosphere's vertices around the fitted model into the store (the views
    within ``max_view_gap_deg`` of an observed direction; each Gaussian from its front only)."""
    gaussians = read_gaussians_ply(ply_path)
    cfg = GaussianReconConfig(**config)
    store = RunStore.open(store_path)
    views, K = gaussian_mesh_inputs(gaussians, cfg, progress, _keyframes(store), store.K)
    store.write_views(views, K)
    return {"views": len(views), "peak_rss_mb": _peak_rss_mb()}


def fuse_views(store_path: str, mesh_path: str, tsdf: dict) -> dict:
    """TSDF-fuse the stored virtual views -> ``mesh.ply`` (largest component, vertex colours)."""
    stored = RunStore.open(store_path, mode="r").views()
    if stored is None:
        raise RuntimeError(f"{store_path}: no rendered views in the store; run the gs_views stage first")
    views, K = stored
    mesh = fuse_tsdf(views, K, TsdfConfig(**tsdf))
    mesh.export(mesh_path)
    return {"vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces)), "peak_rss_mb": _peak_rss_mb()}


def fuse_keyframes(store_path: str, mesh_path: str, tsdf: dict) -> dict:
    """TSDF-fuse the masked keyframes with their poses -> ``mesh.ply`` (the cheaper route)."""
    store = RunStore.open(store_path, mode="r")
    mesh = fuse_tsdf(_keyframes(store), store.K, TsdfConfig(**tsdf))
    mesh.export(mesh_path)
    return {"vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces))}


def texture_mesh(store_path: str, mesh_path: str, obj_path: str, texture: dict) -> dict:
    """UV-atlas ``mesh.ply`` and bake its texture from the keyframes -> ``textured_mesh.obj/.mtl/.png``."""
    import trimesh

    store = RunStore.open(store_path, mode="r")
    textured = bake_texture(trimesh.load(mesh_path, force="mesh"), _keyframes(store), store.K,
                            TextureConfig(**texture))
    write_textured_obj(Path(obj_path), textured)
    light = textured.light
    fitted = "none" if light is None or light is UNLIT else \
        f"towards {np.round(light.towards_light, 3).tolist()} ambient {light.ambient:.3f}"
    return {"texture_px": int(textured.texture.shape[0]), "seen": round(textured.seen, 4),
            "faces": int(len(textured.faces)), "light": fitted}


def reconstruct(store_path: Path, out_dir: Path, recon: dict, ray_cfg, progress: bool) -> dict[str, float]:
    """Run the configured route's stages that are not done yet; returns seconds per stage run."""
    method = recon.get("method", "keyframe_tsdf")
    if method not in METHODS:
        raise ValueError(f"recon.method must be one of {METHODS}. Got {method!r}")
    tsdf = {k: v for k, v in recon.items() if k not in ("method", "gaussians", "texture")}
    texture = dict(recon.get("texture") or {})
    recon = {k: v for k, v in recon.items() if k != "texture"}  # texture settings re-bake the texture only
    light, heavy = remote_options(ray_cfg), offline_options(ray_cfg)
    mesh_path, ply_path = out_dir / "mesh.ply", out_dir / "gaussians.ply"
    obj_path = out_dir / TEXTURED_MESH
    if method == "keyframe_tsdf":
        stages = [("recon", mesh_path, fuse_keyframes, (str(store_path), str(mesh_path), tsdf), light)]
    else:
        gs = dict(recon.get("gaussians") or {})
        stages = [("gs_fit", ply_path, gs_fit_stage, (str(store_path), str(ply_path), gs, progress), heavy),
                  ("gs_views", None, gs_views_stage, (str(store_path), str(ply_path), gs, progress), heavy),
                  ("recon", mesh_path, fuse_views, (str(store_path), str(mesh_path), tsdf), light)]
    if int(texture.get("size_px", 0)) > 0:
        stages.append(("texture", obj_path, texture_mesh,
                       (str(store_path), str(mesh_path), str(obj_path), texture), light))
    store = RunStore.open(store_path)
    before = store.fingerprint("recon")
    if before is not None and before != recon:
        log.warning("reconstruction settings changed since the last run (%s): reconstructing again",
                    ", ".join(changed_keys(before, recon)))
        store.forget_stages([name for name, *_ in stages] + ["gs_fit", "gs_views", "texture"])
    store.set_fingerprint("recon", recon)
    before = store.fingerprint("texture")
    if before is not None and before != texture:
        log.warning("texture settings changed since the last run (%s): baking the texture again",
                    ", ".join(changed_keys(before, texture)))
        store.forget_stages(["texture"])
    store.set_fingerprint("texture", texture)
    seconds: dict[str, float] = {}
    for k, (name, output, task, args, options) in enumerate(stages):
        store = RunStore.open(store_path)
        if store.stage_done(name):
            problem = stage_output_problem(name, store, output)
            if problem is None:
                continue
            log.warning("%s: %s: running it again", name, problem)
            store.forget_stages([later for later, *_ in stages[k:]])
        mark = time.perf_counter()
        info = run_stage(ray_cfg, options, task, *args)
        if name == "recon" and not info.get("faces"):
            mesh_path.unlink(missing_ok=True)  # never leave an empty mesh that looks like a result
            keyframes = len(RunStore.open(store_path, mode="r").keyframes())
            raise GtrError([Problem(mesh_path, f"the reconstructed mesh is empty: {keyframes} keyframe(s) hold "
                                               "too little of the object to fuse (a longer sequence, or one "
                                               "that sees the object from more sides, is needed); the poses "
                                               "are written")])
        digest = {"sha1": file_digest(output)} if output is not None else {}  # to tell it from a file changed since
        RunStore.open(store_path).mark_stage_done(name, {**info, **digest})
        key = "fuse_s" if name == "recon" else name + "_s"   # recon_s is the whole reconstruction's time
        seconds[key] = time.perf_counter() - mark
        log.info("%s: %s (%.1f s)", name, ", ".join(f"{k} {v}" for k, v in info.items()), seconds[key])
    return seconds


def stage_output_problem(name: str, store: RunStore, output: Path | None) -> str | None:
    """Why a finished reconstruction stage's output cannot be used (missing, unreadable, empty), or None:
    a resume checks the data, not only the stage marker."""
    if output is not None and not output.is_file():
        return f"{output} is missing"
    try:
        if name == "gs_fit":
            gaussians = read_gaussians_ply(output)
            if len(gaussians.means) == 0 or not bool(gaussians.means.isfinite().all()):
                return f"{output} holds no (finite) Gaussians"
        elif name == "gs_views":
            if store.views() is None:
                return "the rendered views are missing from the store"
        elif name == "recon":
            import trimesh

            if len(trimesh.load(output, force="mesh").faces) == 0:
                return f"{output} has no faces"
        elif name == "texture":
            for companion in (output.with_suffix(".mtl"), output.with_suffix(".png")):
                if not companion.is_file():
                    return f"{companion} is missing"
            if cv2.imread(str(output.with_suffix(".png"))) is None:
                return f"{output.with_suffix('.png')} cannot be read"
    except GtrError as exc:  # the store names the array and what is wrong with it
        return str(exc)
    except Exception as exc:  # a truncated file or chunk: any decoder error means "do it again"
        return f"{output or 'the stored views'} cannot be read ({type(exc).__name__}: {str(exc)[:80]})"
    recorded = store.stage_info().get(name, {}).get("sha1")  # runs from before the digests have none
    if recorded is not None and file_digest(output) != recorded:
        return f"{output} is not the file this stage wrote (changed or replaced since)"
    return None


def file_digest(path: Path) -> str:
    """SHA-1 of a file's bytes (hex)."""
    digest = hashlib.sha1()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _mask_frames(store: RunStore, count: int = 6) -> list[int]:
    """Frames for the report's mask row: the ``count`` with the most occluder pixels when an occluder
    was seen (in frame order), else ``count`` evenly spaced ones."""
    n = store.n_frames
    results = store.group["results"]
    if "occluder" in results:
        area = np.array([int(np.count_nonzero(results["occluder"][i])) for i in range(n)])
        if area.max() > 0:
            return sorted(np.argsort(-area, kind="stable")[:count].tolist())
    return sorted(set(np.linspace(0, n - 1, min(count, n)).round().astype(int).tolist()))


def write_report(store_path: str, out_dir: str, gt_poses: list | None) -> dict:
    """``report.png`` (3DGS and mesh from six orthogonal views) and ``trajectory.png`` in the run folder.

    The 3DGS row shows ``gaussians.ply`` when the 3DGS route ran, else the keyframes' initial Gaussians
    (labelled "3DGS init": no fitting was done on the keyframe-TSDF route).
    """
    import trimesh

    from gtr.metrics.pose import align_first_frame
    from gtr.splat.gaussians import Gaussians, init_from_rgbd
    from gtr.viz.report import (mask_overlay, mask_row, render_gaussian_views, render_mesh_views, six_view_sheet,
                                trajectory_plot, write_png)

    out = Path(out_dir)
    store = RunStore.open(store_path, mode="r")
    ply = out / "gaussians.ply"
    if ply.is_file():
        gaussians, label = read_gaussians_ply(ply), "3DGS"
    else:
        parts = [init_from_rgbd(rgb, depth, mask, store.K, pose, stride_px=2) for rgb, depth, mask, pose in
                 _keyframes(store) if mask.any()]
        gaussians, label = Gaussians.concat(parts), "3DGS init"
    mesh = trimesh.load(out / "mesh.ply", force="mesh")
    centre = mesh.bounds.mean(axis=0) if len(mesh.vertices) else gaussians.means.mean(0).numpy()
    radius = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]) / 2) if len(mesh.vertices) else 0.1
    rows = {label: render_gaussian_views(gaussians, centre, radius)}
    if len(mesh.faces):
        rows["mesh"] = render_mesh_views(mesh, centre, radius)
    sheet = six_view_sheet(rows)
    tiles = [(f"frame {store.frame_ids[i]}", mask_overlay(store.rgb(i), r.mask, r.occluder))
             for i in _mask_frames(store) if (r := store.result(i)) is not None and r.mask is not None]
    if tiles:  # the masks tracking used (green) and what stood in front of the object (red)
        sheet = np.concatenate([sheet, mask_row(tiles)], axis=0)
    write_png(out / "report.png", sheet)
    poses = store.poses()
    gt = np.asarray(gt_poses) if gt_poses is not None else None
    estimated = align_first_frame(poses, gt) if gt is not None else poses
    write_png(out / "trajectory.png", trajectory_plot(estimated, gt))
    return {"report": str(out / "report.png"), "trajectory": str(out / "trajectory.png")}
