"""TSDF fusion of masked RGB-D keyframes in the object frame (open3d VoxelBlockGrid) -> coloured mesh.

The legacy ScalableTSDFVolume returns empty meshes on open3d 0.20; the tensor
VoxelBlockGrid is used instead. Poses are ob_in_cam, i.e. the object->camera extrinsic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import open3d.core as o3c
import trimesh


@dataclass
class TsdfConfig:
    voxel_m: float = 0.002
    block_resolution: int = 16
    block_count: int = 8000
    depth_max_m: float = 3.0
    trunc_voxels: float = 6.0


def largest_component(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The connected component with the most faces (floaters removed)."""
    if len(mesh.faces) == 0:
        return mesh
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    keep = labels == np.bincount(labels).argmax()
    return mesh.submesh([np.flatnonzero(keep)], append=True)


def canonical_order(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The same mesh with vertices sorted by (x, y, z) and faces sorted, each face starting at its smallest
    vertex index (orientation kept): TSDF block hashing and marching cubes run in parallel and emit the
    same surface in a different order from run to run, so identical runs write identical files."""
    if len(mesh.faces) == 0:
        return mesh
    vertices = np.asarray(mesh.vertices)
    order = np.lexsort((vertices[:, 2], vertices[:, 1], vertices[:, 0]))
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    faces = rank[np.asarray(mesh.faces)]
    start = faces.argmin(axis=1)[:, None]   # each face from its smallest index, the cyclic order kept
    faces = np.take_along_axis(faces, (start + np.arange(3)) % 3, axis=1)
    faces = faces[np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0]))]
    colours = mesh.visual.vertex_colors[order] if mesh.visual.kind == "vertex" else None
    return trimesh.Trimesh(vertices[order], faces, vertex_colors=colours, process=False)


def fuse_tsdf(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], K: np.ndarray,
              config: TsdfConfig = TsdfConfig()) -> trimesh.Trimesh:
    """Fuse ``(rgb uint8 [H,W,3], depth metres [H,W], mask bool [H,W], ob_in_cam 4x4)`` frames.

    Returns the largest connected component of the marching-cubes mesh, vertex colours in [0, 255],
    in the object frame (metres), in :func:`canonical_order`.
    """
    device = o3c.Device("CPU:0")
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
        attr_channels=((1), (1), (3)), voxel_size=config.voxel_m, block_resolution=config.block_resolution,
        block_count=config.block_count, device=device)
    intrinsic = o3c.Tensor(np.asarray(K, np.float64))
    for rgb, depth_m, mask, ob_in_cam in frames:
        depth_mm = np.where(mask & (depth_m > 0), np.round(depth_m * 1000.0), 0).astype(np.uint16)
        if not depth_mm.any():
            continue
        depth = o3d.t.geometry.Image(o3c.Tensor(depth_mm))
        color = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(rgb, dtype=np.uint8)))
        extrinsic = o3c.Tensor(np.asarray(ob_in_cam, np.float64))
        blocks = grid.compute_unique_block_coordinates(depth, intrinsic, extrinsic, 1000.0, config.depth_max_m,
                                                       trunc_voxel_multiplier=config.trunc_voxels)
        grid.integrate(blocks, depth, color, intrinsic, intrinsic, extrinsic, 1000.0, config.depth_max_m,
                       trunc_voxel_multiplier=config.trunc_voxels)
    extracted = grid.extract_triangle_mesh().to_legacy()
    vertices = np.asarray(extracted.vertices)
    if len(vertices) == 0:
        return trimesh.Trimesh()
    colours = np.clip(np.asarray(extracted.vertex_colors) * 255.0, 0, 255).astype(np.uint8)
    mesh = trimesh.Trimesh(vertices, np.asarray(extracted.triangles), vertex_colors=colours, process=False)
    return canonical_order(largest_component(mesh))
