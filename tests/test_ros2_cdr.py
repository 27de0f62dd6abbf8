"""The Rust ROS 2 CDR encoder (crates/pourit-ros2) read back by rosbags: the ``ros2_encode``
example (``$POURIT_ROS2_ENCODE``, built by ``cargo test``) writes every fixture message as the Rust
side encodes it, and rosbags' ``deserialize_cdr`` must give the same values (the other direction,
rosbags' bytes decoded and matched byte for byte by Rust, is crates/pourit-ros2/tests/ros2_fixtures.rs).
"""

import importlib.util
import subprocess

import pytest
from rust_tools import REPO, binary

pytest.importorskip("rosbags")


def _fixtures_module():
    spec = importlib.util.spec_from_file_location("gen_ros2_fixtures", REPO / "scripts/gen-ros2-fixtures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def rust_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("ros2_rust")
    subprocess.run([str(binary("POURIT_ROS2_ENCODE", "ros2_encode example")), str(out)], check=True)
    return out


def test_rosbags_decodes_every_rust_message(rust_dir):
    gen = _fixtures_module()
    files = sorted(p.name for p in rust_dir.glob("*.cdr"))
    assert len(files) == len(gen.values()) == 24
    assert gen.check(rust_dir) == 0


def test_the_check_fails_on_a_changed_value(rust_dir, tmp_path):
    """A negative control: one float changed in the Rust bytes is reported."""
    gen = _fixtures_module()
    for p in rust_dir.iterdir():
        (tmp_path / p.name).write_bytes(p.read_bytes())
    path = tmp_path / "geometry_msgs__msg__Point.cdr"
    data = bytearray(path.read_bytes())
    data[-1] ^= 0x40  # the sign/exponent byte of z
    path.write_bytes(bytes(data))
    assert gen.check(tmp_path) == 1
