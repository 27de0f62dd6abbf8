"""The files of one rendered frame, as the dataset, the sequences and the composites write them:
the picture and the mask as PNG, and the calibration and pose files (``geometry.POSE_FILES``) with
the frame's ground truth as ``<name>_scene.json``."""

from __future__ import annotations

import json
import os

import numpy as np
from PIL import Image

from .geometry import write_pose_files


def save_png(path, arr):
    """An image (uint8) as PNG, compression level 6."""
    Image.fromarray(arr).save(path, format="PNG", compress_level=6)


def write_frame_files(meta_dir: str, name: str, rec: dict, K: np.ndarray, camera_from_source: np.ndarray,
                      base_from_camera: np.ndarray) -> None:
    """A frame's calibration and pose files (``geometry.write_pose_files``) and its ground truth
    ``rec`` as ``<name>_scene.json`` (compact, sorted keys) in ``meta_dir``."""
    write_pose_files(os.path.join(meta_dir, name), K, camera_from_source, base_from_camera)
    with open(os.path.join(meta_dir, f"{name}_scene.json"), "w") as f:
        json.dump(rec, f, separators=(",", ":"), sort_keys=True)
