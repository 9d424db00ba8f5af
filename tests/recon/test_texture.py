"""The textured mesh: a UV atlas, a texture baked from the views, the light they were shaded by, and an
OBJ + MTL + PNG that trimesh and open3d load and that re-renders the views it came from."""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
import trimesh

from gtr.io.sequence import open_sequence
from gtr.recon.texture import (TextureConfig, TexturedMesh, bake_texture, masked_psnr, render_textured,
                               write_textured_obj)
from gtr.synth.generate import SynthSpec, generate_sequence


@pytest.fixture(scope="module")
def box_views(tmp_path_factory):
    """12 views of a 24-frame 320x240 box turn (GT mesh subdivided to 1 cm, GT poses) and the light."""
    path = generate_sequence(SynthSpec(object="box", frames=24, width=320, height=240),
                             tmp_path_factory.mktemp("tex") / "box", progress=False)
    seq = open_sequence(path, check_images=False)
    poses = seq.gt_poses()
    gt = trimesh.load(path / "gt_mesh.ply", force="mesh")
    mesh = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(gt.vertices, gt.faces, 0.01))
    frames = [(seq.rgb(i), seq.depth_m(i), seq.mask(i), poses[i]) for i in range(0, 24, 2)]
    scene = json.loads((path / "synth.json").read_text())["scene"]
    return mesh, frames, seq.K, scene


@pytest.fixture(scope="module")
def baked(box_views) -> TexturedMesh:
    mesh, frames, K, _ = box_views
    return bake_texture(mesh, frames, K, TextureConfig(size_px=512))


def _psnrs(textured: TexturedMesh, frames, K, light) -> np.ndarray:
    return np.array([masked_psnr(render_textured(textured, K, pose, depth.shape, light)[0], rgb, mask)
                     for rgb, depth, mask, pose in frames])


def test_the_camera_fixed_light_is_recovered(baked, box_views):
    *_, scene = box_views
    truth = np.asarray(scene["towards_light"]) / np.linalg.norm(scene["towards_light"])
    angle = np.degrees(np.arccos(np.clip(baked.light.towards_light @ truth, -1, 1)))
    assert angle < 2.0, (baked.light, truth)
    assert abs(baked.light.ambient - scene["ambient"] / (scene["ambient"] + scene["diffuse"])) < 0.03
    assert baked.seen > 0.85


def test_the_albedo_shaded_by_the_light_re_renders_every_view(baked, box_views):
    mesh, frames, K, _ = box_views
    lit = _psnrs(baked, frames, K, baked.light)
    seen_as_is = bake_texture(mesh, frames, K, TextureConfig(size_px=512, delight=False))
    unlit = _psnrs(seen_as_is, frames, K, None)
    # Measured: lit median 21.9 dB (worst 20.2), the texture of what was seen 19.9 dB (worst 17.3): a
    # single texture cannot hold each view's shading; the albedo under the recovered light can.
    assert np.median(lit) > 21.0 and lit.min() > 19.5, lit
    assert np.median(lit) > np.median(unlit) + 1.0, (lit, unlit)


def test_too_little_turn_to_see_the_light_keeps_the_texture_as_seen(box_views):
    mesh, frames, K, _ = box_views
    textured = bake_texture(mesh, frames[:2], K, TextureConfig(size_px=256))
    assert textured.light is not None and textured.light.ambient == 1.0  # shading 1: nothing divided out


def test_the_obj_loads_in_trimesh_and_open3d_and_renders_the_same(baked, box_views, tmp_path):
    _, frames, K, _ = box_views
    obj, mtl, png = write_textured_obj(tmp_path / "textured_mesh.obj", baked)
    assert mtl.read_text().strip().endswith("map_Kd textured_mesh.png") and png.is_file()
    loaded = trimesh.load(obj, force="mesh", process=False)
    assert isinstance(loaded.visual, trimesh.visual.TextureVisuals)
    assert loaded.visual.material.image.size == (512, 512) and len(loaded.faces) == len(baked.faces)
    again = TexturedMesh(np.asarray(loaded.vertices), np.asarray(loaded.faces),
                         np.asarray(loaded.visual.uv)[np.asarray(loaded.faces)],
                         np.asarray(loaded.visual.material.image.convert("RGB")), baked.seen)
    rgb, depth, mask, pose = frames[3]
    before, hit = render_textured(baked, K, pose, depth.shape, baked.light)
    after, hit_again = render_textured(again, K, pose, depth.shape, baked.light)
    assert (hit == hit_again).mean() > 0.999 and masked_psnr(before, after, hit & hit_again) > 40.0
    legacy = o3d.io.read_triangle_mesh(str(obj), True)
    assert legacy.has_textures() and legacy.has_triangle_uvs() and len(legacy.triangles) == len(baked.faces)
    assert np.asarray(legacy.textures[0]).shape[:2] == (512, 512)
