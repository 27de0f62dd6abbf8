import hashlib
import os

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

REAL_DIR = "/work/shared/data/pourit-examples"


@pytest.fixture(scope="session")
def real_dir():
    d = os.environ.get("POURIT_EXAMPLES", REAL_DIR)
    if not os.path.isdir(d):
        pytest.skip("real example frames not available")
    return d


@pytest.fixture(scope="session")
def tiny_synth(tmp_path_factory):
    """A tiny rendered dataset (seen train/val, unseen val), shared by the tests."""
    from pourit_train.render import render_dataset

    out = tmp_path_factory.mktemp("synth")
    render_dataset(str(out), seed=5, counts={"seen": {"train": 6, "val": 4}, "unseen": {"val": 3}}, progress=False)
    return str(out)


def torch_or_skip():
    return pytest.importorskip("torch")


@pytest.fixture(scope="module")
def model():
    """The ONNX model the Rust-driving tests use: ``POURIT_MODEL`` or the shipped one."""
    from pathlib import Path

    from rust_tools import REPO, require

    p = Path(os.environ.get("POURIT_MODEL", REPO / "models/pourit-lite0.onnx"))
    require("ONNX model", p)
    return p


def tree_hash(root):
    """sha256 of every file below ``root`` (relative path -> hex digest): byte-identity of outputs."""
    h = {}
    for dp, _, fs in os.walk(root):
        for f in fs:
            p = os.path.join(dp, f)
            h[os.path.relpath(p, root)] = hashlib.sha256(open(p, "rb").read()).hexdigest()
    return h
