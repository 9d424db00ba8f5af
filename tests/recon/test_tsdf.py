"""TSDF meshes come out in one canonical order (identical runs write identical files)."""

from __future__ import annotations

import numpy as np
import trimesh

from gtr.recon.tsdf import canonical_order


def test_any_vertex_and_face_order_gives_the_same_mesh_arrays():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    mesh.visual.vertex_colors = (np.arange(len(mesh.vertices))[:, None] * [7, 11, 13, 0] % 255 + [0, 0, 0, 255]
                                 ).astype(np.uint8)
    rng = np.random.default_rng(0)
    order = rng.permutation(len(mesh.vertices))
    inverse = np.argsort(order)
    faces = inverse[mesh.faces][rng.permutation(len(mesh.faces))]
    faces = np.stack([np.roll(f, rng.integers(3)) for f in faces])   # each face from another corner
    shuffled = trimesh.Trimesh(mesh.vertices[order], faces, vertex_colors=mesh.visual.vertex_colors[order],
                               process=False)
    a, b = canonical_order(mesh), canonical_order(shuffled)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.visual.vertex_colors, b.visual.vertex_colors)
    # The same surface, orientation kept: normals still point out of the sphere.
    assert np.allclose(a.area, mesh.area) and (np.einsum("ij,ij->i", a.face_normals, a.triangles_center) > 0).all()
