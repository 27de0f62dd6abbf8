"""The scene's solid objects as shaded polygons: revolved container meshes (outer and inner wall,
bottom, rim; opaque or glass) and boxes (the robot arm), drawn far to near with the painter's
algorithm on a supersampled pillow image (Lambert and Blinn-Phong shading, back faces culled
for opaque objects)."""

from __future__ import annotations

import math

import numpy as np
from PIL import Image, ImageDraw

from .containers import Container
from .geometry import normalize, project


def container_faces(c: Container, material: dict, label: tuple | None, n_ang: int = 28, n_s: int = 14):
    """List of (vertices (k,3) object frame, normal (3,), rgb, alpha, inner) faces.
    Object frame: axis +y, origin at the centre of the height."""
    s = np.linspace(0, 1, n_s + 1)
    r = c.radius(s)
    y = (s - 0.5) * c.height
    th = min(0.004, 0.25 * float(r.min()))
    ang = np.linspace(0, 2 * np.pi, n_ang + 1)
    ca, sa = np.cos(ang), np.sin(ang)
    base = np.asarray(material["rgb"], dtype=np.float64)
    alpha = float(material.get("alpha", 1.0)) if material["kind"] == "glass" else 1.0
    faces = []
    dr = np.gradient(r, y)
    for k in range(n_s):
        col = base
        if label is not None and 0.25 < s[k] < 0.6:
            col = np.asarray(label)
        for a in range(n_ang):
            am = 0.5 * (ang[a] + ang[a + 1])
            nrm = normalize([math.cos(am), -0.5 * (dr[k] + dr[k + 1]), math.sin(am)])
            vo = np.array([[r[k] * ca[a], y[k], r[k] * sa[a]], [r[k] * ca[a + 1], y[k], r[k] * sa[a + 1]],
                           [r[k + 1] * ca[a + 1], y[k + 1], r[k + 1] * sa[a + 1]], [r[k + 1] * ca[a], y[k + 1], r[k + 1] * sa[a]]])
            faces.append((vo, nrm, col, alpha, False))
            ri0, ri1 = r[k] - th, r[k + 1] - th
            vi = np.array([[ri0 * ca[a], y[k] + (th if k == 0 else 0), ri0 * sa[a]], [ri0 * ca[a + 1], y[k] + (th if k == 0 else 0), ri0 * sa[a + 1]],
                           [ri1 * ca[a + 1], y[k + 1], ri1 * sa[a + 1]], [ri1 * ca[a], y[k + 1], ri1 * sa[a]]])
            faces.append((vi, -nrm, base * 0.8, alpha, True))
    # bottom (outer, normal -y) and inner bottom (normal +y) as fans of quads
    for a in range(n_ang):
        vb = np.array([[0, y[0], 0], [r[0] * ca[a], y[0], r[0] * sa[a]], [r[0] * ca[a + 1], y[0], r[0] * sa[a + 1]]])
        faces.append((vb, np.array([0, -1.0, 0]), base, alpha, False))
        ri = r[0] - th
        vib = np.array([[0, y[0] + th, 0], [ri * ca[a], y[0] + th, ri * sa[a]], [ri * ca[a + 1], y[0] + th, ri * sa[a + 1]]])
        faces.append((vib, np.array([0, 1.0, 0]), base * 0.7, alpha, True))
        rt, rti = r[-1], r[-1] - th
        vr = np.array([[rt * ca[a], y[-1], rt * sa[a]], [rt * ca[a + 1], y[-1], rt * sa[a + 1]],
                       [rti * ca[a + 1], y[-1], rti * sa[a + 1]], [rti * ca[a], y[-1], rti * sa[a]]])
        faces.append((vr, np.array([0, 1.0, 0]), base, alpha, False))
    return faces


def box_faces(size, rgb):
    """The six faces of a box of ``size`` (x, y, z extents, m) centred at its origin, in the
    format of ``container_faces``."""
    sx, sy, sz = np.asarray(size) / 2
    faces = []
    rgb = np.asarray(rgb, dtype=np.float64)
    for axis in range(3):
        for sign in (-1, 1):
            nrm = np.zeros(3)
            nrm[axis] = sign
            o1, o2 = [i for i in range(3) if i != axis]
            quad = []
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis] = sign
                p[o1], p[o2] = a, b
                quad.append(p * [sx, sy, sz])
            faces.append((np.array(quad), nrm, rgb, 1.0, False))
    return faces


def draw_faces(img2x: Image.Image, faces, camera_from_object, K, light, ss: int = 2, cull: bool = True):
    """Painter's algorithm: shade and draw faces (far first) on a supersampled RGB image."""
    R, t = camera_from_object[:3, :3], camera_from_object[:3, 3]
    draw = ImageDraw.Draw(img2x, "RGBA")
    items = []
    for verts, nrm, rgb, alpha, inner in faces:
        pc = verts @ R.T + t
        if np.any(pc[:, 2] < 0.05):
            continue
        nc = R @ nrm
        centre = pc.mean(0)
        facing = float(np.dot(nc, -centre))
        if cull and alpha >= 1.0 and facing <= 0:
            continue
        view = normalize(-centre)
        diff = max(0.0, float(np.dot(nc, light)))
        if facing < 0:  # seen from behind (glass): flip for shading
            diff = max(0.0, float(np.dot(-nc, light)))
        hvec = normalize(light + view)
        spec = max(0.0, float(np.dot(nc if facing >= 0 else -nc, hvec))) ** 30
        amb = 0.35 if not inner else 0.22
        col = np.asarray(rgb) * (amb + 0.75 * diff) + (0.5 if alpha < 1 else 0.25) * spec
        a = alpha if alpha >= 1 else min(1.0, alpha + 0.6 * spec)
        uv = project(K, pc) * ss + (ss - 1) / 2.0
        items.append((centre[2], [tuple(p) for p in uv], tuple(int(round(255 * min(1.0, c))) for c in col) + (int(round(255 * a)),)))
    items.sort(key=lambda x: -x[0])
    for _, poly, fill in items:
        draw.polygon(poly, fill=fill)
