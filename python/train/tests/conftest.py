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
