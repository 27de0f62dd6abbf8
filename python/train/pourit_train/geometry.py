"""Small geometry helpers shared by the renderer, the ROI crop and the tests (numpy only): the
default camera, rotations and rigid transforms, projection, and the frame files' matrices.
Lifting pixels onto the lifting plane is ``lifting``.

Conventions (same as the real example files and the runtime):
- pixel coordinates (u, v): u = column, v = row, the centre of pixel (row i, column j) is at
  (u, v) = (j, i) (OpenCV convention, K maps camera points to these coordinates);
- transforms are named ``a_from_b`` (maps b coordinates into frame a), as in the Rust code:
  ``camera_from_source`` maps object (source container) coordinates to camera coordinates (the
  examples' ``_Tobj2cam.txt``), ``base_from_camera`` camera to robot base (``_Tcam2base.txt``);
- robot base +z is "up" (against gravity): ``UP``.
"""

from __future__ import annotations

import numpy as np

# The real example frames' intrinsics (their *_camK.txt files), 480x480 crops.
DEFAULT_K = np.array(
    [
        [6.060253295898437500e02, 0.0, 2.376029663085937500e02],
        [0.0, 6.058736572265625000e02, 2.494052124023437500e02],
        [0.0, 0.0, 1.0],
    ]
)

#: Robot base +z: up, against gravity.
UP = np.array([0.0, 0.0, 1.0])

# The real frames' hand-eye transform (camera -> robot base).
DEFAULT_BASE_FROM_CAMERA = np.array(
    [
        [1.104005639247118697e-02, 3.235810323898867802e-01, -9.461360539755085952e-01, 9.100163756093732070e-01],
        [9.998828702535235147e-01, 6.458025570411751737e-03, 1.387586679481833674e-02, -2.792491413806108547e-04],
        [1.060013813243437797e-02, -9.461784236512832402e-01, -3.234718344591172023e-01, 9.810014811647256305e-01],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


def normalize(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if n == 0:
        raise ValueError("zero vector")
    return v / n


def rot_axis_angle(axis, angle: float) -> np.ndarray:
    """Rodrigues rotation matrix (right-handed, angle in radians)."""
    a = normalize(axis)
    x, y, z = a
    c, s = np.cos(angle), np.sin(angle)
    C = 1 - c
    return np.array(
        [
            [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
        ]
    )


def make_T(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


def inv_T(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def transform(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    pts = np.asarray(pts, dtype=np.float64)
    return pts @ T[:3, :3].T + T[:3, 3]


def project(K: np.ndarray, pts_cam: np.ndarray) -> np.ndarray:
    """(N,3) camera points -> (N,2) pixel coordinates (u, v)."""
    p = np.asarray(pts_cam, dtype=np.float64)
    uvw = p @ K.T
    return uvw[:, :2] / uvw[:, 2:3]


#: A frame's calibration and pose files, ``<stem>_<suffix>.txt`` (the example frames' layout, which
#: the Rust side reads too), by the key that holds each matrix in memory.
POSE_FILES = {"camK": "camK", "camera_from_source": "Tobj2cam", "base_from_camera": "Tcam2base"}


def write_matrix_txt(path, M: np.ndarray) -> None:
    """Write a matrix like the example files: whitespace separated, ``%.18e``, one row a line."""
    np.savetxt(path, np.asarray(M, dtype=np.float64), fmt="%.18e")


def read_matrix_txt(path) -> np.ndarray:
    return np.loadtxt(path, dtype=np.float64)


def write_pose_files(stem: str, K: np.ndarray, camera_from_source: np.ndarray, base_from_camera: np.ndarray) -> None:
    """A frame's calibration and pose files, ``<stem>_camK.txt``, ``_Tobj2cam.txt`` and
    ``_Tcam2base.txt`` (``POSE_FILES``)."""
    for key, M in (("camK", K), ("camera_from_source", camera_from_source), ("base_from_camera", base_from_camera)):
        write_matrix_txt(f"{stem}_{POSE_FILES[key]}.txt", M)
