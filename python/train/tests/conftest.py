"""Fixtures of the package's unit tests. The end-to-end tests (<repo>/tests) share ``examples_dir``
and ``real_dir`` from this file."""

import hashlib
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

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


@pytest.fixture(scope="session")
def easy_set(tmp_path_factory):
    """A tiny training set (test_train_export, test_distributed). Positives: a bright thin vertical
    bar on a noisy grey background; negatives: no bar."""
    root = tmp_path_factory.mktemp("easy")
    rng = np.random.default_rng(0)
    labels = {}
    for split, n in (("train", 16), ("val", 6)):
        os.makedirs(root / "JPEGImages" / split)
        os.makedirs(root / "Annotations" / split)
        names = []
        for i in range(n):
            img = (100 + rng.normal(0, 10, (64, 64, 3))).clip(0, 255)
            m = np.zeros((64, 64), np.uint8)
            if i % 2 == 0:
                c = int(rng.integers(15, 50))
                img[8:56, c:c + 3] = 250
                m[8:56, c:c + 3] = 255
            name = f"{len(labels):06d}_rgb"
            Image.fromarray(img.astype(np.uint8)).save(root / "JPEGImages" / split / f"{name}.png")
            Image.fromarray(m).save(root / "Annotations" / split / f"{name}.png")
            labels[name] = np.array([float(i % 2 == 0)], np.float32)
            names.append(name)
        (root / f"{split}.txt").write_text("\n".join(names) + "\n")
    with open(root / "cls_labels_onehot.npy", "wb") as f:
        pickle.dump(labels, f)
    return str(root)
