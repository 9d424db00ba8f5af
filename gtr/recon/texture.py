"""A textured mesh from the keyframes: UV atlas, texture baked from the keyframe images, OBJ + MTL + PNG.

The mesh (object frame, metres) gets a UV atlas (open3d's UVAtlas, Iso-charts); every texel's surface point
and normal are baked from the vertices (open3d ``bake_vertex_attr_textures``); each keyframe (RGB, depth,
mask, ``ob_in_cam``) colours the texels it sees — inside its mask, at a depth within ``depth_tol_m`` of
the measured one, facing it by at least ``min_cosine`` — blended with weight cosine ** ``cosine_power``
so that the most frontal views dominate. A turning object in front of a static camera is shaded
differently in every keyframe (the lights are fixed in the camera frame), so with ``delight`` a
directional light + ambient share is fitted to how each texel's brightness changes across keyframes and
the texture is the albedo under it (:func:`estimate_light`). Texels no keyframe saw keep the mesh's
vertex colour. UV convention: OBJ's (v up): texture row 0 is v = 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import open3d.core as o3c
import trimesh

Frame = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # rgb uint8, depth m, mask bool, ob_in_cam


@dataclass
class TextureConfig:
    size_px: int = 1024          # the texture's side (square); 0 = no textured mesh
    atlas_partitions: int = 4    # UVAtlas runs on this many mesh parts in parallel (1 = one chart set, slow)
    depth_tol_m: float = 0.01    # a keyframe sees a texel when its measured depth is within this
    min_cosine: float = 0.2      # ... and the surface faces it by at least this cosine
    cosine_power: float = 4.0    # blend weight of a view = cosine ** this
    delight: bool = True         # bake the albedo under an estimated camera-fixed light (else what was seen)
    light_samples: int = 4000    # texels the light is fitted on
    light_min_views: int = 6     # fewer views than this (each seeing 1 % of the texels): no light fitted


@dataclass
class Light:
    """A directional light fixed in the camera frame (a static camera under fixed room lights):
    shading = ambient + (1 - ambient) * max(0, n · towards_light), n the camera-frame surface normal."""
    towards_light: np.ndarray   # (3,) camera-frame unit vector
    ambient: float

    def shading(self, normals_cam: np.ndarray) -> np.ndarray:
        return self.ambient + (1.0 - self.ambient) * np.maximum(normals_cam @ self.towards_light, 0.0)


UNLIT = Light(np.array([0.0, 0.0, -1.0]), 1.0)  # shading 1 everywhere: the texture is what the camera saw


@dataclass
class TexturedMesh:
    """Vertices (N,3) metres, object frame; faces (F,3); per-corner UVs (F,3,2) in [0,1], v up; texture
    (S,S,3) uint8 RGB (row 0 = v 1); ``seen`` = share of the atlas's texels some keyframe coloured."""
    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    texture: np.ndarray
    seen: float
    light: Light | None = None     # the light the albedo is under (UNLIT: the texture is what was seen)


def _atlas(mesh: trimesh.Trimesh, config: TextureConfig) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Per-corner UVs and the baked texel maps: ``xyz``, ``normal``, ``rgb`` (vertex colour 0..1), ``inside``."""
    legacy = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(mesh.vertices, np.float64)),
                                       o3d.utility.Vector3iVector(np.asarray(mesh.faces, np.int32)))
    legacy.compute_vertex_normals()
    tmesh = o3d.t.geometry.TriangleMesh.from_legacy(legacy)
    tmesh.compute_uvatlas(size=config.size_px, parallel_partitions=max(config.atlas_partitions, 1))
    n = len(mesh.vertices)
    colours = np.asarray(mesh.visual.vertex_colors)[:, :3] / 255.0 if mesh.visual.kind == "vertex" \
        else np.full((n, 3), 0.5)
    tmesh.vertex["xyz"] = o3c.Tensor(np.asarray(mesh.vertices, np.float32))
    tmesh.vertex["normal"] = o3c.Tensor(np.asarray(legacy.vertex_normals, np.float32))
    tmesh.vertex["rgb"] = o3c.Tensor(colours.astype(np.float32))
    tmesh.vertex["inside"] = o3c.Tensor(np.ones((n, 1), np.float32))
    baked = tmesh.bake_vertex_attr_textures(config.size_px, {"xyz", "normal", "rgb", "inside"}, margin=2.0,
                                            fill=0.0, update_material=False)
    return tmesh.triangle.texture_uvs.numpy(), {k: v.numpy() for k, v in baked.items()}


@dataclass
class _View:
    """What one keyframe saw: texel indices, their colour (0..255), blend weight; its object->camera R."""
    texels: np.ndarray
    colour: np.ndarray
    weight: np.ndarray
    rotation: np.ndarray


def _observe(points: np.ndarray, normals: np.ndarray, frame: Frame, K: np.ndarray, config: TextureConfig) -> _View:
    """The texels ``frame`` sees (facing it by ``min_cosine``, in its mask, depth within ``depth_tol_m``)."""
    rgb, depth, mask, ob_in_cam = frame
    h, w = depth.shape
    rotation = ob_in_cam[:3, :3].astype(np.float32)
    cam = points @ rotation.T + ob_in_cam[:3, 3].astype(np.float32)
    distance = np.linalg.norm(cam, axis=1)
    cosine = -np.einsum("ij,ij->i", normals @ rotation.T, cam) / np.maximum(distance, 1e-9)
    idx = np.flatnonzero((cosine >= config.min_cosine) & (cam[:, 2] > 1e-6))  # facing it: about half
    z = cam[idx, 2]
    u = K[0, 0] * cam[idx, 0] / z + K[0, 2]
    v = K[1, 1] * cam[idx, 1] / z + K[1, 2]
    col, row = np.round(u).astype(np.int32), np.round(v).astype(np.int32)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    idx, z, u, v, col, row = idx[inside], z[inside], u[inside], v[inside], col[inside], row[inside]
    measured = depth[row, col]
    keep = (mask[row, col] > 0) & (measured > 0) & (np.abs(measured - z) < config.depth_tol_m)
    idx, u, v = idx[keep], u[keep], v[keep]
    colour = sample_bilinear(rgb, u, v) if len(idx) else np.zeros((0, 3), np.float32)
    weight = (cosine[idx] ** config.cosine_power).astype(np.float32)
    return _View(idx, colour, weight, ob_in_cam[:3, :3].copy())


def _albedo(views: list[_View], normals: np.ndarray, light: Light, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Per texel the colour that, shaded by ``light``, best fits its views (weighted least squares):
    Σ w s I / Σ w s²; and the weight sum (0 = unseen)."""
    numerator, denominator, weights = np.zeros((count, 3)), np.zeros(count), np.zeros(count)
    for view in views:
        shade = light.shading(normals[view.texels] @ view.rotation.T)
        numerator[view.texels] += (view.weight * shade)[:, None] * view.colour
        denominator[view.texels] += view.weight * shade ** 2
        weights[view.texels] += view.weight
    albedo = numerator / np.maximum(denominator, 1e-12)[:, None]
    return albedo, weights


def estimate_light(views: list[_View], normals: np.ndarray, samples: int = 4000, min_views: int = 6,
                   seed: int = 0) -> Light | None:
    """The camera-fixed directional light and ambient share that best explain how each texel's
    brightness changes from view to view (albedo eliminated per texel; robust loss against highlights),
    fitted on ``samples`` texels seen by at least two views. None when the views cannot tell it: fewer
    than ``min_views`` views each seeing 1 % of the texels (a few views of a few faces fit any light), or
    the shaded model explains less than 10 % more than constant shading."""
    from scipy.optimize import least_squares

    if sum(len(view.texels) >= 0.01 * len(normals) for view in views) < min_views:
        return None

    count = np.zeros(len(normals), int)
    for view in views:
        count[view.texels] += 1
    candidates = np.flatnonzero(count >= 2)
    if len(candidates) < 50:
        return None
    rng = np.random.default_rng(seed)
    chosen = np.sort(rng.choice(candidates, min(samples, len(candidates)), replace=False))
    local = np.full(len(normals), -1)
    local[chosen] = np.arange(len(chosen))
    rows = []
    for view in views:
        keep = local[view.texels] >= 0
        rows.append((local[view.texels[keep]], view.colour[keep].astype(np.float64), view.weight[keep],
                     normals[view.texels[keep]] @ view.rotation.T))
    texel = np.concatenate([r[0] for r in rows])
    colour = np.concatenate([r[1] for r in rows]) / 255.0
    weight = np.sqrt(np.concatenate([r[2] for r in rows]))
    normal = np.concatenate([r[3] for r in rows])

    def light_of(x: np.ndarray) -> Light:
        direction = np.array([np.cos(x[1]) * np.sin(x[0]), np.sin(x[1]) * np.sin(x[0]), -np.cos(x[0])])
        return Light(direction, float(1.0 / (1.0 + np.exp(-x[2]))))

    def residuals(x: np.ndarray) -> np.ndarray:
        shade = light_of(x).shading(normal)
        numerator = np.zeros((len(chosen), 3))
        np.add.at(numerator, texel, (weight ** 2 * shade)[:, None] * colour)
        denominator = np.bincount(texel, weight ** 2 * shade ** 2, len(chosen))
        albedo = numerator / np.maximum(denominator, 1e-12)[:, None]
        return ((albedo[texel] * shade[:, None] - colour) * weight[:, None]).ravel()

    def robust_cost(x: np.ndarray) -> float:
        return float(np.sum(np.log1p((residuals(x) / 0.05) ** 2)))

    flat_cost = robust_cost(np.array([0.0, 0.0, 20.0]))   # ambient share 1: constant shading
    # A coarse grid over the camera-side hemisphere and three ambient shares, then one polish.
    grid = [np.array([polar, azimuth, logit]) for polar in (0.2, 0.6, 1.0, 1.3)
            for azimuth in np.linspace(0, 2 * np.pi, 12, endpoint=False) for logit in (-1.0, 0.0, 1.0)]
    start = min(grid, key=robust_cost)
    best = least_squares(residuals, start, loss="cauchy", f_scale=0.05, max_nfev=100,
                         bounds=([0.0, -np.inf, -4.0], [1.4, np.inf, 4.0]))  # the light on the camera's side
    if robust_cost(best.x) > 0.9 * flat_cost:
        return None
    return light_of(best.x)


def bake_texture(mesh: trimesh.Trimesh, frames: list[Frame], K: np.ndarray,
                 config: TextureConfig = TextureConfig()) -> TexturedMesh:
    """UV-atlas ``mesh`` (object frame) and bake its texture from ``frames`` (K: 3x3 pixels); with
    ``delight`` the texture is the albedo under the estimated camera-fixed light (``TexturedMesh.light``)."""
    if len(mesh.faces) == 0:
        raise ValueError("cannot texture an empty mesh")
    uvs, maps = _atlas(mesh, config)
    inside = maps["inside"][..., 0] > 0.5
    points = maps["xyz"][inside].astype(np.float32)
    normals = maps["normal"][inside].astype(np.float32)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    views = [_observe(points, normals, frame, K, config) for frame in frames]
    light = (estimate_light(views, normals, config.light_samples, config.light_min_views)
             if config.delight else None) or UNLIT
    albedo, weights = _albedo(views, normals, light, len(points))
    seen = weights > 0
    colours = maps["rgb"][inside] * 255.0
    colours[seen] = albedo[seen]
    texture = np.zeros((config.size_px, config.size_px, 3), np.uint8)
    texture[inside] = np.clip(np.round(colours), 0, 255).astype(np.uint8)
    texture = _pad_islands(texture, inside)
    return TexturedMesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), uvs, texture,
                        float(seen.mean()) if len(seen) else 0.0, light)


def sample_bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray, width: int = 4096) -> np.ndarray:
    """``image`` (H,W,C) at pixel coordinates (x, y) (n,), bilinear, edges replicated -> (n, C) float32
    (cv2.remap in rows of ``width``: it takes at most 32767 columns)."""
    n = len(x)
    rows = max(-(-n // width), 1)
    pad = rows * width - n
    mx = np.concatenate([np.asarray(x, np.float32), np.zeros(pad, np.float32)]).reshape(rows, width)
    my = np.concatenate([np.asarray(y, np.float32), np.zeros(pad, np.float32)]).reshape(rows, width)
    out = cv2.remap(image.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * width, -1)[:n]


def _pad_islands(texture: np.ndarray, inside: np.ndarray, pixels: int = 4) -> np.ndarray:
    """Grow each UV island's colours a few texels outwards (bilinear lookups at a chart's edge and mipmaps
    then never mix in the black between charts)."""
    out, filled = texture.copy(), inside.copy()
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(pixels):
        grown = cv2.dilate(filled.astype(np.uint8), kernel).astype(bool) & ~filled
        if not grown.any():
            break
        total = cv2.blur(out.astype(np.float32) * filled[..., None], (3, 3))
        count = cv2.blur(filled.astype(np.float32), (3, 3))[..., None]
        out[grown] = np.clip(total[grown] / np.maximum(count[grown], 1e-6), 0, 255).astype(np.uint8)
        filled |= grown
    return out


def write_textured_obj(path: Path, textured: TexturedMesh) -> list[Path]:
    """``path`` (.obj) + the ``.mtl`` and ``.png`` beside it, same stem; returns the three paths. Vertices
    are split where a vertex has several UVs (a chart seam); faces keep the mesh's orientation."""
    path = Path(path)
    mtl, png = path.with_suffix(".mtl"), path.with_suffix(".png")
    corners = textured.faces.reshape(-1)
    uv_corners = textured.uvs.reshape(-1, 2)
    keys = np.concatenate([corners[:, None].astype(np.float64), np.round(uv_corners * 1e6)], axis=1)
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    first = np.zeros(len(unique), np.int64)
    first[inverse[::-1]] = np.arange(len(inverse))[::-1]
    vertices = textured.vertices[corners[first]]
    uvs = uv_corners[first]
    faces = inverse.reshape(-1, 3) + 1
    cv2.imwrite(str(png), cv2.cvtColor(textured.texture, cv2.COLOR_RGB2BGR))
    mtl.write_text(f"newmtl material0\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {png.name}\n")
    with open(path, "w") as f:
        f.write(f"# gtr textured mesh: object frame, metres\nmtllib {mtl.name}\nusemtl material0\n")
        np.savetxt(f, vertices, fmt="v %.6f %.6f %.6f")
        np.savetxt(f, uvs, fmt="vt %.6f %.6f")
        np.savetxt(f, np.repeat(faces, 2, axis=1), fmt="f %d/%d %d/%d %d/%d")
    return [path, mtl, png]


def smooth_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (N,3) with vertices at one position welded (a UV seam splits them)."""
    _, weld = np.unique(np.round(vertices * 1e6), axis=0, return_inverse=True)
    weld = weld.reshape(-1)
    face_normals = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    summed = np.zeros((weld.max() + 1, 3))
    for corner in range(3):
        np.add.at(summed, weld[faces[:, corner]], face_normals)
    normals = summed[weld]
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def render_textured(textured: TexturedMesh, K: np.ndarray, ob_in_cam: np.ndarray, shape: tuple[int, int],
                    light: Light | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast the textured mesh at ``ob_in_cam`` (bilinear texture; shaded by ``light`` with smooth
    normals when given, else the texture as is): (rgb uint8 [H,W,3], hit mask [H,W])."""
    h, w = shape
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3c.Tensor(textured.vertices.astype(np.float32)),
                        o3c.Tensor(textured.faces.astype(np.uint32)))
    centred = np.asarray(K, np.float64).copy()
    centred[:2, 2] += 0.5  # open3d casts through pixel corners; gtr's (OpenCV) pixel centres are integers
    rays = scene.create_rays_pinhole(o3c.Tensor(centred),
                                     o3c.Tensor(ob_in_cam.astype(np.float64)), w, h)  # world (object) -> camera
    hit = scene.cast_rays(rays)
    face = hit["primitive_ids"].numpy().astype(np.int64)
    found = face != scene.INVALID_ID
    bary = hit["primitive_uvs"].numpy()
    corner = textured.uvs[face[found]]                      # (n,3,2)
    a, b = bary[found][:, 0:1], bary[found][:, 1:2]
    uv = corner[:, 0] * (1 - a - b) + corner[:, 1] * a + corner[:, 2] * b
    size = textured.texture.shape[0]
    x = (uv[:, 0] * size - 0.5).astype(np.float32)
    y = ((1.0 - uv[:, 1]) * size - 0.5).astype(np.float32)
    colour = sample_bilinear(textured.texture, x, y)
    if light is not None:
        normals = smooth_normals(textured.vertices, textured.faces)[textured.faces[face[found]]]
        normal = normals[:, 0] * (1 - a - b) + normals[:, 1] * a + normals[:, 2] * b
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        colour = colour * light.shading(normal @ ob_in_cam[:3, :3].T)[:, None]
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[found] = np.clip(np.round(colour), 0, 255).astype(np.uint8)
    return rgb, found


def masked_psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """PSNR (dB, 8-bit peak) of two RGB images over ``mask``."""
    diff = a[mask].astype(np.float64) - b[mask].astype(np.float64)
    mse = float(np.mean(diff ** 2)) if diff.size else float("nan")
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0 ** 2 / mse)
