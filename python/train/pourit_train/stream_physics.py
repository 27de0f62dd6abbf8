"""The poured stream's physics, from first principles (numpy only; metres, seconds, base frame).

The jet leaves the lip with a speed v0 along the container's neck axis projected onto the lifting
plane (``exit_direction``; the plane is ``lifting.lifting_plane_base``) and falls ballistically
under gravity (``ballistic``), so it stays in that plane. Its radius follows mass continuity,
r = w0/2 sqrt(v0 / |v|) (``jet_radius``: it thins as it accelerates), and a small wobble in the
plane, perpendicular to the curve and growing over its first 3 cm, breaks the perfect parabola
(``wobble``). The renderer's scenes (``scene.stream_curve``) and the composites
(``composite.ballistic_stream``) end the curve where their scenes say.
"""

from __future__ import annotations

import numpy as np

from .geometry import normalize

G = 9.81  # gravity (m/s^2), along -z of the base frame


def exit_direction(base_from_source: np.ndarray, n: np.ndarray) -> np.ndarray:
    """The jet's initial direction: the neck axis (the object's +y column of ``base_from_source``,
    4x4 or its 3x3 rotation) projected onto the plane of unit normal ``n``."""
    y = np.asarray(base_from_source)[:3, 1]
    return normalize(y - np.dot(y, n) * n)


def ballistic(lip: np.ndarray, velocity: np.ndarray, ts: np.ndarray):
    """The jet at times ``ts`` (s) after leaving ``lip`` with ``velocity``: points
    lip + v t - g t^2/2 e_z (N, 3) and speeds |v - g t e_z| (N,)."""
    acc = np.array([0.0, 0.0, -G])
    pts = lip[None] + ts[:, None] * velocity[None] + 0.5 * ts[:, None] ** 2 * acc[None]
    speed = np.linalg.norm(velocity[None] + ts[:, None] * acc[None], axis=1)
    return pts, speed


def wobble(pts: np.ndarray, n: np.ndarray, amp: float, freq: float, phase: float):
    """The curve ``pts`` (N >= 2, in the plane of normal ``n``) displaced in the plane,
    perpendicular to its direction, by amp sin(freq s + phase) at arc length s (the amplitude
    ramping up over the first 3 cm): (points, arc length of the undisplaced curve (N,))."""
    tang = np.gradient(pts, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True) + 1e-12
    perp = np.cross(n[None], tang)
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    a = amp * np.clip(arc / 0.03, 0, 1)
    return pts + perp * (a * np.sin(freq * arc + phase))[:, None], arc


def jet_radius(w0: float, v0: float, speed: np.ndarray) -> np.ndarray:
    """The stream's radius at ``speed`` by mass continuity, for diameter ``w0`` at exit speed ``v0``."""
    return 0.5 * w0 * np.sqrt(v0 / np.maximum(speed, 1e-6))
