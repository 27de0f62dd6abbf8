"""The renderer's painter's-algorithm meshes (``pourit_train.meshes.draw_faces``) with the shading
done for all faces of an object at once: the same floating-point operations in the same order and
shapes (each face's vertices a (k,3) @ (3,3) product, each dot product a length-3 ``dot``, the
specular power by the C library's ``pow``), so the polygons and their fills are the same and the
pixels byte-identical (``tests/test_world.py``).

A mesh's faces (``pourit_train.render.scene_faces``) are packed once per episode into arrays by
vertex count (``PackedFaces``); ``draw_packed_faces`` shades and draws them for one pose and
returns the drawn polygons' bounding box.
"""

from __future__ import annotations

import numpy as np
from PIL import ImageDraw


class PackedFaces:
    """One mesh's faces (``meshes.container_faces`` / ``box_faces`` tuples) as arrays, grouped by
    vertex count; ``index`` is each face's place in the original list (its draw order on ties)."""

    def __init__(self, faces):
        self.n = len(faces)
        self.groups = []
        for k in sorted({len(f[0]) for f in faces}):
            idx = np.array([i for i, f in enumerate(faces) if len(f[0]) == k], dtype=np.int64)
            sel = [faces[i] for i in idx]
            self.groups.append({
                "index": idx,
                "verts": np.stack([np.asarray(f[0], dtype=np.float64) for f in sel]),  # (F,k,3)
                "normal": np.stack([np.asarray(f[1], dtype=np.float64) for f in sel]),  # (F,3)
                "rgb": np.stack([np.asarray(f[2], dtype=np.float64) for f in sel]),  # (F,3)
                "alpha": np.array([float(f[3]) for f in sel]),
                "inner": np.array([bool(f[4]) for f in sel]),
            })


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise length-3 dot products, each computed as ``np.dot`` of two vectors computes it."""
    return np.matmul(a[:, None, :], b[:, :, None])[:, 0, 0]


def _normalize_rows(v: np.ndarray) -> np.ndarray:
    """``geometry.normalize`` of each row (``v / np.linalg.norm(v)``)."""
    return v / np.sqrt(_dot(v, v))[:, None]


def draw_packed_faces(draw: ImageDraw.ImageDraw, packed: PackedFaces, camera_from_object, K, light, ss: int = 2,
                      cull: bool = True):
    """``meshes.draw_faces(img2x, faces, camera_from_object, K, light, ss, cull)`` on ``draw`` (an
    RGBA ``ImageDraw`` of the supersampled image). Returns the drawn polygons' bounding box
    (x0, y0, x1, y1) in the supersampled image's pixels (floats), or None when nothing is drawn."""
    R, t = camera_from_object[:3, :3], camera_from_object[:3, 3]
    n = packed.n
    zc = np.empty(n)
    keep = np.zeros(n, bool)
    fills = [None] * n
    polys = [None] * n
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for g in packed.groups:
        pc = np.matmul(g["verts"], R.T) + t  # (F,k,3), each (k,3) @ (3,3) as in draw_faces
        ok = ~np.any(pc[:, :, 2] < 0.05, axis=1)
        nc = np.matmul(R, g["normal"][:, :, None])[:, :, 0]  # R @ nrm per face
        centre = pc.mean(1)
        facing = _dot(nc, -centre)
        alpha = g["alpha"]
        if cull:
            ok &= ~((alpha >= 1.0) & (facing <= 0))
        if not ok.any():
            continue
        pc, nc, centre, facing, alpha = pc[ok], nc[ok], centre[ok], facing[ok], alpha[ok]
        rgb, inner, index = g["rgb"][ok], g["inner"][ok], g["index"][ok]
        view = _normalize_rows(-centre)
        light_rows = np.broadcast_to(light, nc.shape)
        back = facing < 0
        diff = np.where(back, np.maximum(0.0, _dot(-nc, light_rows)), np.maximum(0.0, _dot(nc, light_rows)))
        hvec = _normalize_rows(light[None] + view)
        ns = np.where(back[:, None], -nc, nc)
        spec = np.array([s ** 30 for s in np.maximum(0.0, _dot(ns, hvec)).tolist()])
        amb = np.where(inner, 0.22, 0.35)
        col = rgb * (amb + 0.75 * diff)[:, None] + np.where(alpha < 1, 0.5, 0.25)[:, None] * spec[:, None]
        a = np.where(alpha >= 1, alpha, np.minimum(1.0, alpha + 0.6 * spec))
        fill = np.rint(255 * np.concatenate([np.minimum(1.0, col), a[:, None]], 1)).astype(np.int64)
        uvw = np.matmul(pc, K.T)  # geometry.project per face
        uv = (uvw[:, :, :2] / uvw[:, :, 2:3]) * ss + (ss - 1) / 2.0
        lo = np.minimum(lo, uv.min((0, 1)))
        hi = np.maximum(hi, uv.max((0, 1)))
        zc[index] = centre[:, 2]
        keep[index] = True
        for i, p, f in zip(index.tolist(), uv.tolist(), fill.tolist()):
            polys[i] = [tuple(q) for q in p]
            fills[i] = tuple(f)
    drawn = np.flatnonzero(keep)
    for i in drawn[np.argsort(-zc[drawn], kind="stable")].tolist():
        draw.polygon(polys[i], fill=fills[i])
    return None if len(drawn) == 0 else (lo[0], lo[1], hi[0], hi[1])
