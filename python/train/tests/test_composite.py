"""Streams composited onto real backgrounds (composite.py)."""

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pourit_train import backgrounds as bgm
from pourit_train import composite as cm
from pourit_train.data import PourItSplit
from conftest import tree_hash

REPO = Path(__file__).resolve().parents[3]
REAL = REPO / "data" / "real"
COUNTS = {"train": 10, "val": 3, "test": 3}


@pytest.fixture(scope="module")
def posed_dir(real_dir, tmp_path_factory):
    d = tmp_path_factory.mktemp("bgs")
    bgm.backgrounds_from_examples(real_dir, str(REAL), str(d))
    return str(d)


@pytest.fixture(scope="module")
def comp(posed_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("comp")
    cm.main(["--backgrounds", posed_dir, "--out", str(out), "--seed", "4", "--counts", "train=10,val=3,test=3",
             "--no-progress"])
    return str(out)




def _records(comp):
    root = os.path.join(comp, "realbg")
    for split in COUNTS:
        for n in open(os.path.join(root, f"{split}.txt")).read().split():
            meta = os.path.join(root, "Meta", split, n)
            yield split, n, json.load(open(meta + "_scene.json")), meta


def test_layout_labels_and_determinism(comp, posed_dir, tmp_path):
    again = tmp_path / "again"
    cm.render_composite_dataset(str(again), posed_dir, seed=4, counts=COUNTS, progress=False)
    a, b = tree_hash(comp), tree_hash(str(again))
    assert a == b and len(a) == 1 + 3 + 1 + 16 * 6  # dataset.json, split lists, labels, 6 files a frame
    root = os.path.join(comp, "realbg")
    labels = pickle.load(open(os.path.join(root, "cls_labels_onehot.npy"), "rb"))
    assert len(labels) == 16
    kinds = set()
    for split, n, rec, meta in _records(comp):
        m = np.asarray(Image.open(os.path.join(root, "Annotations", split, n + ".png")))
        assert m.shape == (480, 480) and set(np.unique(m)) <= {0, 255}
        assert labels[n].dtype == np.float32 and labels[n].tolist() == [float(m.any())] == [float(rec["label"])]
        assert rec["stream_pixels"] == int((m > 0).sum())
        kinds.add(rec["kind"])
        if rec["kind"] != "pour":
            assert not m.any()
    assert {"pour", "clean", "distractor"} <= kinds
    # the trainer's reader takes it (with the pose files for the ROI crop)
    sp = PourItSplit(root, "train")
    s = sp.load(0)
    assert s["rgb"].shape == (480, 480, 3) and s["camera_from_source"].shape == (4, 4)
    ds = json.load(open(os.path.join(comp, "dataset.json")))
    assert ds["seed"] == 4 and ds["counts"] == COUNTS
    assert {b["name"] for b in ds["backgrounds"]} >= {"scene1_000248", "scene2_000246", "brick", "rocket"}
    assert all(b["licence"] for b in ds["backgrounds"])


def test_stream_points_lie_in_the_written_lifting_plane(comp):
    n_pour = 0
    for split, n, rec, meta in _records(comp):
        if rec["kind"] != "pour":
            continue
        n_pour += 1
        To = np.loadtxt(meta + "_Tobj2cam.txt")
        Tc = np.loadtxt(meta + "_Tcam2base.txt")
        g = Tc[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        z = To[:3, 2]
        nrm = z - (z @ g) * g
        nrm /= np.linalg.norm(nrm)
        P = np.array(rec["stream"]["points_cam"])
        assert len(P) > 20
        assert np.abs((P - To[:3, 3]) @ nrm).max() < 1e-9
        # base-frame points are the same points; the stream falls (gravity -z in base)
        Pb = np.array(rec["stream"]["points_base"])
        np.testing.assert_allclose(Pb, P @ Tc[:3, :3].T + Tc[:3, 3], atol=1e-9)
        assert Pb[-1, 2] < Pb[0, 2] - 0.02
        if rec["stream"]["end_kind"] == "cup_mouth_height":
            assert abs(Pb[-1, 2] - rec["stream"]["end_z_base"]) < 0.002  # the wobble moves it by < 1 mm
    assert n_pour >= 3


def test_stream_starts_at_the_lip(comp, real_dir):
    root = os.path.join(comp, "realbg")
    for split, n, rec, meta in _records(comp):
        if rec["kind"] != "pour" or not rec["label"]:
            continue
        m = np.asarray(Image.open(os.path.join(root, "Annotations", split, n + ".png"))) > 0
        K = np.loadtxt(meta + "_camK.txt")
        lip = np.array(rec["stream"]["lip_cam"])
        uv = (K @ lip)[:2] / lip[2]
        ys, xs = np.nonzero(m)
        if not (0 <= uv[0] < 480 and 0 <= uv[1] < 480):
            continue
        assert np.hypot(xs - uv[0], ys - uv[1]).min() <= 2.0
        # a jet that leaves downwards has its top at the lip: no mask pixel higher than the lip
        # disc's radius above it
        r_lip_px = rec["stream"]["radius_m"][0] * K[0, 0] / lip[2]
        if rec["stream"]["direction_base"][2] <= 0:
            assert ys.min() >= uv[1] - r_lip_px - 1
        if rec["background_kind"] == "posed":
            # near the real stream's start in the hand-labelled mask (lip offset <= 1 cm ~ 13 px,
            # pose jitter 2 deg about the 0.5 m far container ~ a few px)
            full = np.asarray(Image.open(REAL / f"{rec['background']}_fullmask.png")) > 0
            fy, fx = np.nonzero(full)
            top = fy <= fy.min() + 2
            assert np.hypot(fx[top].mean() - uv[0], fy[top].mean() - uv[1]) < 25


def test_zero_jitter_lip_is_the_real_lip(posed_dir, monkeypatch):
    """With no offset or jitter the stream starts exactly at the real stream's top."""
    monkeypatch.setattr(cm, "LIP_OFFSET_M", 0.0)
    monkeypatch.setattr(cm, "POSE_JITTER_DEG", 0.0)
    monkeypatch.setattr(cm, "POSE_JITTER_M", 0.0)
    for bg in cm.load_posed_backgrounds(posed_dir):
        fr = cm.composite_frame(bg, np.random.default_rng(0), "pour", ["water"])
        uv = np.array(fr["record"]["stream"]["lip_uv"])
        full = np.asarray(Image.open(REAL / f"{bg['name']}_fullmask.png")) > 0
        fy, fx = np.nonzero(full)
        top = fy <= fy.min() + 2
        assert np.hypot(fx[top].mean() - uv[0], fy[top].mean() - uv[1]) < 4
        # the real streams leave rightwards and downwards; so do the composited ones
        pts = np.array(fr["record"]["stream"]["points_cam"])
        K = bg["camK"]
        p = (pts @ K.T)[:, :2] / pts[:, 2:3]
        assert p[len(p) // 4, 0] > p[0, 0] and p[-1, 1] > p[0, 1] + 30
        np.testing.assert_allclose(fr["camera_from_source"], bg["camera_from_source"], atol=1e-12)


def test_generic_backgrounds_only(tmp_path):
    out = tmp_path / "g"
    s = cm.render_composite_dataset(str(out), None, seed=2, counts={"train": 6}, generic=["brick", "rocket"],
                                    progress=False)
    assert s["splits"]["train"]["frames"] == 6
    assert {b["name"] for b in s["backgrounds"]} == {"brick", "rocket"}
    for n in open(out / "realbg" / "train.txt").read().split():
        To = np.loadtxt(out / "realbg" / "Meta" / "train" / f"{n}_Tobj2cam.txt")
        assert To.shape == (4, 4) and 0.3 < To[2, 3] < 0.8


def test_missing_pose_file_is_named(tmp_path):
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(tmp_path / "x_bg.png")
    with pytest.raises(FileNotFoundError, match="x_camK.txt"):
        cm.load_posed_backgrounds(str(tmp_path))


def test_bad_backgrounds_directory_is_a_named_error(tmp_path, capsys):
    assert cm.main(["--backgrounds", str(tmp_path / "nope"), "--out", str(tmp_path / "o"), "--generic", "none"]) == 2
    assert "nope" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert cm.main(["--backgrounds", str(tmp_path / "empty"), "--out", str(tmp_path / "o"), "--generic", "none"]) == 2
    assert "no backgrounds" in capsys.readouterr().err
