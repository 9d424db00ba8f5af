"""Shape metrics: Chamfer distance and F-score on meshes with known offsets."""

from __future__ import annotations

import pytest
import trimesh

from gtr.metrics.shape import evaluate_shape
from gtr.synth.objects import make_object


def inflated(mesh: trimesh.Trimesh, offset_m: float) -> trimesh.Trimesh:
    """Every vertex moved ``offset_m`` along its normal."""
    moved = mesh.copy()
    moved.vertices = mesh.vertices + mesh.vertex_normals * offset_m
    return moved


@pytest.fixture(scope="module")
def can_mesh() -> trimesh.Trimesh:
    return make_object("can").mesh


def test_identical_meshes_score_zero(can_mesh):
    metrics = evaluate_shape(can_mesh, can_mesh.copy())
    assert metrics.chamfer_mm < 1e-3 and metrics.f_score == 1.0 and metrics.samples >= 30_000


def test_mesh_offset_by_1mm_gives_cd_1mm():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.05)
    metrics = evaluate_shape(inflated(sphere, 0.001), sphere)
    assert metrics.chamfer_mm == pytest.approx(1.0, abs=0.03)
    assert metrics.f_score == 1.0


def test_offset_beyond_threshold_fails_f_score():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.05)
    metrics = evaluate_shape(inflated(sphere, 0.006), sphere)
    assert metrics.chamfer_mm == pytest.approx(6.0, abs=0.1) and metrics.f_score == 0.0


def test_partial_reconstruction_lowers_recall():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.05)
    top_half = sphere.submesh([sphere.triangles_center[:, 2] > 0], append=True)
    metrics = evaluate_shape(top_half, sphere)
    assert metrics.precision == 1.0 and 0.4 < metrics.recall < 0.6


def test_empty_reconstruction_is_an_error(can_mesh):
    with pytest.raises(ValueError, match="no faces"):
        evaluate_shape(trimesh.Trimesh(), can_mesh)
