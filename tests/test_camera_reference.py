"""The committed camera model reference (tests/fixtures/camera_reference.json, read by the Rust
camera model's test crates/pourit-core/tests/camera_reference.rs) is OpenCV's output:
regenerated with cv2.projectPoints / cv2.fisheye.projectPoints and compared."""
import subprocess
import sys

import pytest

from rust_tools import REPO

pytest.importorskip("cv2")


def test_the_camera_reference_is_opencvs_output():
    r = subprocess.run([sys.executable, str(REPO / "scripts/make-camera-reference.py"), "--check"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
