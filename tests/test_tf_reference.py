"""The committed tf buffer reference (tests/fixtures/tf_reference.json, read by the Rust buffer's
test crates/pourit-ros2/tests/tf_reference.rs) is SciPy's output: regenerated and compared."""
import subprocess
import sys

import pytest

from rust_tools import REPO

pytest.importorskip("scipy")


def test_the_tf_reference_is_scipys_output():
    r = subprocess.run([sys.executable, str(REPO / "scripts/make-tf-reference.py"), "--check"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
