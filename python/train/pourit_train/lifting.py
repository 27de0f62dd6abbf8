"""Lifting: image pixels to 3D points on the source container's lifting plane (numpy only).

The one implementation of docs/method.md section 2 (paper eq. 7) in Python: the plane goes
through the container origin and its normal is the object's z column (``normal_axis``) with the
gravity component removed, n = z - (z . g) g, so it contains gravity and the container's neck
axis. The runtime's post-processing reference (``postprocess``), the renderer, the composites and
the background tools all lift with these functions.

Transforms are named ``a_from_b`` (b coordinates into frame a): ``camera_from_source`` maps
object (source container) coordinates into the camera frame (``_Tobj2cam.txt``),
``base_from_camera`` camera coordinates into the robot base frame (``_Tcam2base.txt``); robot base
+z is up (against gravity).
"""

from __future__ import annotations

import numpy as np

from .geometry import UP, normalize


def gravity_in_camera(base_from_camera: np.ndarray) -> np.ndarray:
    """Robot base +z axis expressed in the camera frame: ``R_base_from_camera^T @ [0, 0, 1]``.

    (This is the third row of ``R_base_from_camera``.) Used as the gravity direction; its sign does
    not matter for the plane.
    """
    R_base_from_camera = np.asarray(base_from_camera, dtype=np.float64)[:3, :3]
    return R_base_from_camera.T @ np.array([0.0, 0.0, 1.0])


def plane_normal(frame_from_source: np.ndarray, g: np.ndarray, normal_axis: int = 2, normalise: bool = True) -> np.ndarray:
    """Normal of the lifting plane in the frame of ``frame_from_source``: ``n = z - (z . g) g``.

    ``z`` is column ``normal_axis`` of the rotation of ``frame_from_source`` (the container axis
    that the reference treats as the plane normal), ``g`` the gravity direction in the same frame
    (assumed unit length: ``gravity_in_camera`` for ``camera_from_source``, ``UP`` for
    ``base_from_source``). With ``normalise=False`` the raw projection is returned -- that is what
    the reference reports as ``plane_normal_cam`` (its length is ``sqrt(1 - (z . g)^2)``);
    ``kappa`` does not depend on the scale. Degenerate (axis parallel to gravity): NaN.
    """
    R_frame_from_source = np.asarray(frame_from_source, dtype=np.float64)[:3, :3]
    z = R_frame_from_source[:, int(normal_axis)]
    g = np.asarray(g, dtype=np.float64)
    n = z - float(z @ g) * g
    if normalise:
        with np.errstate(divide="ignore", invalid="ignore"):  # degenerate: axis parallel to gravity -> NaN
            n = n / np.linalg.norm(n)
    return n


def lifting_plane(camera_from_source: np.ndarray, base_from_camera: np.ndarray, normal_axis: int = 2):
    """The lifting plane in the camera frame: (point t, unit normal n).

    t is the container origin (translation of ``camera_from_source``), n the ``plane_normal`` for
    gravity ``gravity_in_camera(base_from_camera)``. Raises ValueError when the axis is parallel to
    gravity (no plane).
    """
    n = plane_normal(camera_from_source, gravity_in_camera(base_from_camera), normal_axis, normalise=False)
    return np.asarray(camera_from_source, dtype=np.float64)[:3, 3].copy(), normalize(n)


def lifting_plane_base(base_from_source: np.ndarray, normal_axis: int = 2):
    """The same plane in the robot base frame, where gravity is ``UP``: (point t, unit normal n)."""
    n = plane_normal(base_from_source, UP, normal_axis, normalise=False)
    return np.asarray(base_from_source, dtype=np.float64)[:3, 3].copy(), normalize(n)


def onto_plane(p: np.ndarray, t: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Orthogonal projection of point ``p`` onto the plane through ``t`` with unit normal ``n``."""
    return p - np.dot(p - t, n) * n


def lift(
    pixels_uv: np.ndarray,
    K: np.ndarray,
    camera_from_source: np.ndarray,
    base_from_camera: np.ndarray,
    normal_axis: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """Lift image pixels onto the container's lifting plane (docs/method.md section 2).

    For every pixel ``(u, v)`` (column, row; a pixel's centre is at its integer index, as in
    ``geometry``):

    * ray ``d = K^-1 [u, v, 1]^T``;
    * gravity ``g = R_base_from_camera^T [0, 0, 1]^T`` (base +z seen from the camera);
    * plane normal ``n = z_obj - (z_obj . g) g`` normalised, ``z_obj`` = column
      ``normal_axis`` of ``R_camera_from_source``;
    * plane through ``t`` = translation of ``camera_from_source``;
    * ``kappa = (t . n) / (d . n)``, ``P_cam = kappa d``;
    * ``P_base = R_base_from_camera P_cam + t_base_from_camera``.

    Degenerate geometry is *not* handled, as in the reference: ``n`` near zero (axis parallel
    to gravity) gives NaN, rays parallel to the plane give inf, and intersections behind the
    camera give ``P_cam[:, 2] < 0``. Callers filter as they see fit.

    Args:
        pixels_uv: ``(N, 2)`` array of ``(u, v)``.
        K: 3x3 intrinsics.
        camera_from_source: 4x4 container pose (object -> camera).
        base_from_camera: 4x4 hand-eye transform (camera -> base).
        normal_axis: which object axis is the plane normal (reference: 2 = z).

    Returns:
        ``(P_cam, P_base)``, each ``(N, 3)`` float64.
    """
    uv = np.asarray(pixels_uv, dtype=np.float64).reshape(-1, 2)
    K = np.asarray(K, dtype=np.float64)
    camera_from_source = np.asarray(camera_from_source, dtype=np.float64)
    base_from_camera = np.asarray(base_from_camera, dtype=np.float64)

    homo = np.column_stack([uv, np.ones(len(uv))])
    d = homo @ np.linalg.inv(K).T  # rows are K^-1 [u, v, 1]
    g = gravity_in_camera(base_from_camera)
    n = plane_normal(camera_from_source, g, normal_axis=normal_axis, normalise=True)
    t = camera_from_source[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = float(t @ n) / (d @ n)
    P_cam = kappa[:, None] * d
    P_base = P_cam @ base_from_camera[:3, :3].T + base_from_camera[:3, 3]
    return P_cam, P_base
