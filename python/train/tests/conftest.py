"""Fixtures of the package's unit tests. The end-to-end tests (<repo>/tests) share ``examples_dir``
and ``real_dir`` from this file."""

import hashlib
import os
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")


def examples_dir() -> str:
    """The real example frames: ``$POURIT_EXAMPLES``, else ``<repo>/../shared/data/pourit-examples``
    (beside the clone, as scripts/test.sh has it)."""
    return os.environ.get("POURIT_EXAMPLES") or str(Path(__file__).resolve().parents[3].parent / "shared" / "data" / "pourit-examples")


@pytest.fixture(scope="session")
def real_dir():
    d = examples_dir()
    if not os.path.isdir(d):
        pytest.skip(f"real example frames not available at {d} (set POURIT_EXAMPLES)")
    return d


@pytest.fixture(scope="session")
def tiny_synth(tmp_path_factory):
    """A tiny rendered dataset (seen train/val, unseen val), shared by the tests."""
    from pourit_train.dataset import render_dataset

    out = tmp_path_factory.mktemp("synth")
    render_dataset(str(out), seed=5, counts={"seen": {"train": 6, "val": 4}, "unseen": {"val": 3}}, progress=False)
    return str(out)


def torch_or_skip():
    return pytest.importorskip("torch")


def tree_hash(root):
    """sha256 of every file below ``root`` (relative path -> hex digest): byte-identity of outputs."""
    h = {}
    for dp, _, fs in os.walk(root):
        for f in fs:
            p = os.path.join(dp, f)
            h[os.path.relpath(p, root)] = hashlib.sha256(open(p, "rb").read()).hexdigest()
    return h
