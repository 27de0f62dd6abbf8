"""Pose-estimator noise on the published poses, and the ADD metric.

A pose ``camera_from_object`` is published as ``camera_from_object @ [Exp(omega) | 0]`` with the
translation ``t + delta``: ``omega`` (rad, object frame) and ``delta`` (m, camera frame) are
zero-mean Gaussian per axis with std ``rotation_deg`` and ``translation_m``. With
``correlation_s = tau > 0`` they are first-order Gauss-Markov processes sampled at the frame
times: n_k = rho n_(k-1) + sqrt(1 - rho^2) sigma eps_k, rho = exp(-dt / tau) (stationary std
sigma); with tau = 0 they are white. Each pose is dropped (not published) with probability
``dropout``.

ADD (Hinterstoisser et al. 2012): the mean over the container model's points of the distance
between the point under the true and under the noisy pose.
"""

from __future__ import annotations

import math

import numpy as np

from pourit_train.geometry import rot_axis_angle

from .config import NoiseConfig


def exp_so3(omega: np.ndarray) -> np.ndarray:
    a = float(np.linalg.norm(omega))
    if a == 0.0:
        return np.eye(3)
    return rot_axis_angle(omega / a, a)


class PoseNoise:
    """The noise of one pose stream (deterministic for a generator)."""

    def __init__(self, cfg: NoiseConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.sig_r = math.radians(cfg.rotation_deg)
        self.sig_t = cfg.translation_m
        self._state = None  # (t, omega, delta)

    @property
    def active(self) -> bool:
        return self.sig_r > 0 or self.sig_t > 0 or self.cfg.dropout > 0

    def _draw(self, t: float):
        eps_r, eps_t = self.rng.standard_normal(3), self.rng.standard_normal(3)
        if self._state is None or self.cfg.correlation_s == 0:
            omega, delta = self.sig_r * eps_r, self.sig_t * eps_t
        else:
            t0, o0, d0 = self._state
            rho = math.exp(-max(t - t0, 0.0) / self.cfg.correlation_s)
            k = math.sqrt(max(0.0, 1 - rho * rho))
            omega, delta = rho * o0 + k * self.sig_r * eps_r, rho * d0 + k * self.sig_t * eps_t
        self._state = (t, omega, delta)
        return omega, delta

    def apply(self, camera_from_object: np.ndarray, t: float):
        """The published pose at time ``t`` (s), or None when this pose is dropped. The draws do
        not depend on whether the previous poses were dropped."""
        omega, delta = self._draw(t)
        dropped = self.cfg.dropout > 0 and self.rng.random() < self.cfg.dropout
        T = np.array(camera_from_object, float)
        T[:3, :3] = T[:3, :3] @ exp_so3(omega)
        T[:3, 3] = T[:3, 3] + delta
        return None if dropped else T


def container_points(container, axis: str, n_s: int = 15, n_ang: int = 24) -> np.ndarray:
    """Points on a renderer container's surface of revolution in its object frame: the axis is
    ``y`` (the source frame: +y = neck) or ``z`` (the target frame: z = up); origin at the centre
    of the height."""
    s = np.linspace(0, 1, n_s)
    r = np.asarray(container.radius(s), float)
    h = (s - 0.5) * container.height
    a = np.linspace(0, 2 * np.pi, n_ang, endpoint=False)
    rr, aa = np.meshgrid(r, a, indexing="ij")
    hh = np.repeat(h[:, None], n_ang, 1)
    c, sn = rr * np.cos(aa), rr * np.sin(aa)
    if axis == "y":
        pts = np.stack([c, hh, sn], -1)
    elif axis == "z":
        pts = np.stack([c, sn, hh], -1)
    else:
        raise ValueError(f"container_points: axis must be 'y' or 'z', got {axis!r}")
    return pts.reshape(-1, 3)


def add_metric(T_true: np.ndarray, T_est: np.ndarray, points: np.ndarray) -> float:
    """ADD: mean_i |T_true p_i - T_est p_i| (m)."""
    a = points @ T_true[:3, :3].T + T_true[:3, 3]
    b = points @ T_est[:3, :3].T + T_est[:3, 3]
    return float(np.linalg.norm(a - b, axis=1).mean())
