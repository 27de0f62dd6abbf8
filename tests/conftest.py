"""Fixtures of the end-to-end tests: the Rust binaries (prebuilt, named by POURIT_CLI_RELEASE,
POURIT_DAEMON_RELEASE and POURIT_CLI, see rust_tools.py) driven on the committed sample and the real
example frames.

``examples_dir`` and the ``real_dir`` fixture are the package tests' (python/train/tests/conftest.py),
loaded from that file under a name of their own so that one definition serves both folders.
"""

import importlib.util
import os
from pathlib import Path

import pytest
from rust_tools import REPO, require


def _package_conftest():
    spec = importlib.util.spec_from_file_location("pourit_train_tests_conftest", REPO / "python/train/tests/conftest.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_shared = _package_conftest()
examples_dir = _shared.examples_dir
real_dir = _shared.real_dir


@pytest.fixture(scope="module")
def model():
    """The ONNX model the Rust-driving tests use: ``POURIT_MODEL`` or the shipped one."""
    p = Path(os.environ.get("POURIT_MODEL", REPO / "models/pourit-lite0.onnx"))
    require("ONNX model", p)
    return p
