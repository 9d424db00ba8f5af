"""Randomised generator (variety=random, occluder=hand): geometry exact, draws differ per seed, scene parts."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import trimesh

from gtr.geometry import backproject, invert_pose, transform_points
from gtr.io.sequence import open_sequence
from gtr.metrics.shape import distances_to_surface
from gtr.synth.generate import SynthSpec, build_scene, generate_sequence
from gtr.synth.objects import PROCEDURAL_OBJECTS
from gtr.synth.prints import PRINT_FAMILIES, draw_print
from gtr.synth.render import Lighting, RaycastRenderer, default_intrinsics
from gtr.synth.scene import support_table
from gtr.synth.variants import make_random_object, random_print_family


def _small(name: str, seed: int, tmp_path, **kw):
    spec = SynthSpec(object=name, frames=4, seed=seed, width=240, height=180, variety="random", **kw)
    return open_sequence(generate_sequence(spec, tmp_path / f"{name}_{seed}", progress=False))


@pytest.mark.parametrize("name", PROCEDURAL_OBJECTS)
def test_random_objects_render_on_their_gt_mesh(name, tmp_path):
    seq = _small(name, 2000, tmp_path)
    gt_mesh = trimesh.load(seq.gt_mesh_path, force="mesh")
    assert gt_mesh.is_watertight
    for index in (0, 3):
        mask = seq.mask(index)
        assert mask.sum() > 300, (name, index, mask.sum())
        points = transform_points(invert_pose(seq.gt_pose(index)), backproject(seq.depth_m(index), seq.K, mask))
        assert distances_to_surface(points, gt_mesh).max() < 0.001


def test_draws_differ_per_seed_and_repeat_per_seed():
    a, b = make_random_object("drill", 5), make_random_object("drill", 5)
    assert a.shape == b.shape and a.print_family == b.print_family
    shapes = {json.dumps(make_random_object("drill", s).shape) for s in range(6)}
    assert len(shapes) == 6
    families = {make_random_object(n, s).print_family for n in ("box", "spray") for s in range(12)}
    assert len(families) >= 4
    # Axis-symmetric objects never get a plain print (their spin would be unobservable).
    assert all(make_random_object("can", s).print_family != "plain" for s in range(20))


def test_the_print_family_is_known_from_the_seed_without_building_the_object():
    """``random_print_family`` is the family ``make_random_object`` draws; the banded development cans
    and bottles the spin graph is worked on (session 33) come from it."""
    for name in ("can", "bottle", "spray", "box"):
        for seed in (1000, 1003, 1025, 2002):
            assert random_print_family(name, seed) == make_random_object(name, seed).print_family, (name, seed)
    assert [s for s in range(1000, 1045) if random_print_family("can", s) == "stripes"] == [
        1023, 1025, 1030, 1036, 1040, 1044]
    assert random_print_family("bottle", 1003) == random_print_family("bottle", 1008) == "stripes"


@pytest.mark.parametrize("family", PRINT_FAMILIES)
def test_print_families_are_valid_images(family):
    name, texture = draw_print(256, np.random.default_rng(0), family)
    assert name == family and texture.shape == (256, 256, 3) and texture.dtype == np.float32
    assert 0.0 <= texture.min() and texture.max() <= 1.0
    assert texture.std() > 0.005  # never a single flat colour


def test_table_under_the_object_and_cast_shadows(tmp_path):
    seq = _small("drill", 2001, tmp_path)
    depth, mask = seq.depth_m(0), seq.mask(0)
    rows = np.flatnonzero(mask.any(axis=1))
    below = depth[min(rows[-1] + 5, seq.height - 1)]
    assert np.all(below > 0) and np.median(below) < 1.0  # the table, nearer than the wall
    # Shadows: the same frame rendered with shadows off is brighter on the table (cast shadow) and on the
    # drill itself (its handle and battery shadow its body).
    obj = make_random_object("drill", 2001)
    info = json.loads((seq.root / "synth.json").read_text())
    K = default_intrinsics(240, 180)
    poses = np.stack([seq.gt_pose(i) for i in range(len(seq))])
    table = support_table(np.random.default_rng(0), obj.mesh, poses, np.array([0.0, -0.94, -0.34]))
    renders = {}
    for shadows in (True, False):
        lit = Lighting(tuple(info["scene"]["towards_light"]), info["scene"]["ambient"], info["scene"]["diffuse"],
                       shadows)
        renders[shadows] = RaycastRenderer(obj, K, 240, 180, None, lit, table=table).render(poses[0])
    darker = (renders[False].rgb - renders[True].rgb).max(axis=2) > 0.05
    assert darker[~renders[True].mask].sum() > 50  # the cast shadow on the table
    assert not (renders[True].rgb > renders[False].rgb + 1e-6).any()  # shadows only ever darken


def test_hand_occluder_is_excluded_from_the_mask(tmp_path):
    spec = SynthSpec(object="can", frames=24, seed=2002, width=240, height=180, variety="random", occluder="hand")
    root = generate_sequence(spec, tmp_path / "hand", progress=False)
    seq = open_sequence(root)
    info = json.loads((root / "synth.json").read_text())
    assert 0.1 < info["scene"]["occluded_share"]["max"] <= 1.0
    hidden = 0
    for index in range(len(seq)):
        occluder = cv2.imread(str(root / "masks_occluder" / f"{index:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
        mask = seq.mask(index)
        assert not (occluder & mask).any()
        if occluder.any():
            # The hand is in front: its depth is nearer than the object's.
            assert np.median(seq.depth_m(index)[occluder]) < np.median(seq.depth_m(index)[mask]) - 0.05
            hidden += 1
    assert hidden > 0


def _side_shading_steps(scene, spec: SynthSpec, shading_edge_share: float) -> float:
    """The largest jump in shading alone (a white print) between neighbouring pixels across a can's side,
    inside its silhouette and away from its rims (the middle half of the rows): a smooth cylinder under one
    light has none, whatever the light. ``scene``: ``build_scene(spec)``."""
    renderer = RaycastRenderer(scene.obj, scene.K, spec.width, spec.height, None, scene.lighting,
                               shading_edge_share=shading_edge_share)
    renderer.obj.albedo = lambda points, normals: np.ones((len(points), 3))
    frame = renderer.render(scene.poses[0])
    inside = cv2.erode(frame.mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    rows = np.flatnonzero(inside.any(axis=1))
    middle = slice(rows[0] + len(rows) // 4, rows[-1] - len(rows) // 4)
    grey, inside = frame.rgb[middle].mean(axis=2), inside[middle]
    both = inside[:, 1:] & inside[:, :-1]
    return float(np.abs(np.diff(grey, axis=1))[both].max())


def test_a_can_side_has_no_shadow_band_bound_to_its_facets():
    """Session 19: a vertex normal averaged over a can's rim chamfer was interpolated down its whole
    side (one triangle tall), so a lit strip near the terminator carried a shading normal its geometry
    contradicts; the shadow rays then cut a hard band there that moved with the facets, not the print
    (development can s1009: a 17-level step in its rendering; 0.107 in white shading, now 0.015). The
    randomised scenes cut long triangles first."""
    spec = SynthSpec(object="can", frames=120, seed=1009, variety="random")
    scene = build_scene(spec)
    assert scene.shading_edge_share > 0
    before = _side_shading_steps(scene, spec, 0.0)
    now = _side_shading_steps(scene, spec, scene.shading_edge_share)
    assert before > 0.06 and now < 0.03, (before, now)  # measured 0.107 and 0.015
