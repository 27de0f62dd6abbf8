import json
import os
import pickle

import numpy as np
from PIL import Image

from pourit_train.dataset import render_dataset
from pourit_train.geometry import project, read_matrix_txt
from pourit_train.lifting import lift, lifting_plane
from pourit_train.render import render_frame
from pourit_train.scene import sample_frame, source_rotation_base
from pourit_train.sequence import render_sequence
from conftest import tree_hash




def test_dataset_layout_and_determinism(tmp_path, tiny_synth):
    again = tmp_path / "again"
    render_dataset(str(again), seed=5, counts={"seen": {"train": 6, "val": 4}, "unseen": {"val": 3}}, progress=False)
    a, b = tree_hash(tiny_synth), tree_hash(str(again))
    assert a == b and len(a) > 50
    seen = os.path.join(tiny_synth, "seen")
    names = open(os.path.join(seen, "val.txt")).read().split()
    assert len(names) == 4 and all(n.endswith("_rgb") for n in names)
    for n in names:
        assert os.path.exists(os.path.join(seen, "JPEGImages", "val", n + ".png"))
        m = np.asarray(Image.open(os.path.join(seen, "Annotations", "val", n + ".png")))
        assert set(np.unique(m)) <= {0, 255}
        for k in ("camK", "Tobj2cam", "Tcam2base"):
            M = read_matrix_txt(os.path.join(seen, "Meta", "val", f"{n}_{k}.txt"))
            assert M.shape == ((3, 3) if k == "camK" else (4, 4))
    labels = pickle.load(open(os.path.join(seen, "cls_labels_onehot.npy"), "rb"))
    assert set(labels) >= set(names)
    for n in names:
        rec = json.load(open(os.path.join(seen, "Meta", "val", n + "_scene.json")))
        m = np.asarray(Image.open(os.path.join(seen, "Annotations", "val", n + ".png")))
        assert labels[n].dtype == np.float32 and labels[n][0] == float(m.any()) == rec["label"]
    # a different seed gives different images
    other = tmp_path / "other"
    render_dataset(str(other), seed=6, counts={"seen": {"val": 1}}, progress=False)
    assert tree_hash(str(other))["seen/JPEGImages/val/000000_rgb.png"] != a["seen/JPEGImages/train/000000_rgb.png"]


def test_example_matrix_format(tiny_synth):
    p = os.path.join(tiny_synth, "seen", "Meta", "val")
    f = sorted(x for x in os.listdir(p) if x.endswith("_Tobj2cam.txt"))[0]
    lines = open(os.path.join(p, f)).read().strip().split("\n")
    assert len(lines) == 4 and all(len(ln.split(" ")) == 4 for ln in lines)
    assert "e+00" in lines[3] or "e-" in lines[0]


def test_stream_geometry_exact():
    checked = 0
    for i in range(6):
        p, style, fx, kind = sample_frame(2, "seen" if i % 2 else "unseen", i, kind="pour")
        rgb, mask, geo = render_frame(p, style, fx)
        P = geo["stream_cam"]
        # every ground-truth point lies in the runtime's lifting plane
        t, n = lifting_plane(geo["camera_from_source"], p.base_from_camera)
        assert np.abs((P - t) @ n).max() < 1e-9
        # base-frame points are the same points
        Pb = (P @ p.base_from_camera[:3, :3].T) + p.base_from_camera[:3, 3]
        assert np.allclose(Pb, geo["stream_base"], atol=1e-9)
        # its projection lies on its own mask pixels
        uv = project(p.K, P)
        j = np.round(uv).astype(int)
        ok = (j[:, 0] >= 0) & (j[:, 0] < p.width) & (j[:, 1] >= 0) & (j[:, 1] < p.height)
        assert ok.sum() > 10
        assert (mask[j[ok, 1], j[ok, 0]] > 0).all()
        # lifting those pixels recovers the 3D points
        Q, _ = lift(uv[ok], p.K, geo["camera_from_source"], p.base_from_camera)
        assert np.abs(Q - P[ok]).max() < 1e-9
        # the stream falls (base z decreases) and ends at the landing point
        assert geo["stream_base"][-1, 2] < geo["stream_base"][0, 2]
        assert np.allclose(geo["landing_base"], geo["stream_base"][-1])
        checked += 1
    assert checked == 6


def test_negatives_have_no_stream():
    for i, kind in enumerate(["no_pour", "upright", "out_of_view"]):
        p, style, fx, k = sample_frame(3, "seen", i, kind=kind)
        rgb, mask, geo = render_frame(p, style, fx)
        assert not mask.any()
        assert rgb.shape == (480, 480, 3) and rgb.dtype == np.uint8


def test_sequence_mode(tmp_path):
    seq = render_sequence(str(tmp_path), seed=1, duration=0.2, rate=20.0, target_motion="linear", progress=False)
    assert seq["frames"] == 4 and np.allclose(seq["timestamps"], [0, 0.05, 0.1, 0.15])
    recs = [json.load(open(tmp_path / "frames" / f"{i:06d}_scene.json")) for i in range(4)]
    assert [r["timestamp"] for r in recs] == seq["timestamps"]
    assert all(os.path.exists(tmp_path / "frames" / f"{i:06d}_Tobj2cam.txt") for i in range(4))
    # the target moves linearly
    xs = np.array([r["target"]["mouth_centre_base"] for r in recs])
    d = np.diff(xs, axis=0)
    assert np.allclose(d, d[0], atol=1e-12) and np.linalg.norm(d[0]) > 0


def test_sequence_source_moves_smoothly_from_the_first_frame():
    """The container turns about one fixed lip point: no jump between frames 0 and 1 (the
    upright first frame used to pick an arbitrary rim point and jump by the mouth diameter)."""
    from pourit_train.sequence import sequence_frame_params, sequence_plan

    for seed in (1, 2, 3):
        plan, _ = sequence_plan(seed, duration=3.0)
        ts = np.array([sequence_frame_params(plan, i / 30.0)[0].source_t_base for i in range(30)])
        steps = np.linalg.norm(np.diff(ts, axis=0), axis=1)
        # the 30 Hz tilt-up is smooth (raised cosine): consecutive steps change slowly
        assert steps[0] <= 2.5 * steps[1] + 1e-4, steps[:4]
        assert steps.max() < 0.012, steps.max()
        # the lip stays where it was at full tilt (the pivot of the rotation)
        for i in (0, 10, 29):
            p, tilt = sequence_frame_params(plan, i / 30.0)
            R = source_rotation_base(p.pour_dir, tilt, p.roll, p.z_sign)
            lift = max(0.0, 1.0 - tilt / plan["tilt_pour"]) * p.source.height
            lip = p.source_t_base + R @ plan["lip_obj"] - np.array([0, 0, lift])
            assert np.allclose(lip, plan["lip_world"], atol=1e-12)


def test_negative_twin_differs_only_by_the_liquid():
    from pourit_train.distractors import sample_distractors
    from pourit_train.seeds import keyed_rng

    for i in range(6):
        p, style, fx, kind = sample_frame(7, "seen", i, kind="pour")
        dis = sample_distractors(keyed_rng(7, 1, i, 19), 480, 480, prob=1.0)
        rgb, mask, geo = render_frame(p, style, fx, distractors=dis, twin=True)
        twin = geo["twin_rgb"]
        assert mask.any() and twin.shape == rgb.shape
        d = np.abs(rgb.astype(int) - twin.astype(int)).sum(-1)
        # where the stream is, the images differ clearly ...
        assert d[mask > 0].mean() > 20
        # ... and away from it (beyond the JPEG blocks and blur it touches) they are the same
        far = np.ones_like(mask, bool)
        ys, xs = np.nonzero(mask)
        for y, x in zip(ys[::3], xs[::3]):
            far[max(0, y - 24):y + 25, max(0, x - 24):x + 25] = False
        assert np.abs(d[far]).max() <= 2, np.abs(d[far]).max()


def test_distractors_do_not_change_the_label():
    from pourit_train.distractors import sample_distractors
    from pourit_train.seeds import keyed_rng

    p, style, fx, kind = sample_frame(3, "seen", 0, kind="no_pour")
    dis = sample_distractors(keyed_rng(3, 1, 0, 19), 480, 480, prob=1.0)
    assert dis and all(d["kind"] in ("cable", "specular", "reflection") for d in dis)
    rgb0, m0, _ = render_frame(p, style, np.random.default_rng(0))
    rgb1, m1, _ = render_frame(p, style, np.random.default_rng(0), distractors=dis)
    assert not m1.any() and not m0.any()
    assert np.abs(rgb0.astype(int) - rgb1.astype(int)).sum(-1).max() > 30  # they are drawn


def test_trickles_are_thin_slow_pours_just_past_the_threshold_and_off_by_default():
    import math

    from pourit_train.scene import TRICKLE_TILT_DEG, TRICKLE_V0_M_S, TRICKLE_W0_M

    # trickle_prob = 0 draws the frames of before, frame for frame
    for i in range(20):
        a, _, _, ka = sample_frame(1, "seen", i)
        b, _, _, kb = sample_frame(1, "seen", i, trickle_prob=0.0)
        assert ka == kb and a.tilt == b.tilt and a.v0 == b.v0 and a.w0 == b.w0
    kinds = [sample_frame(1, "seen", i, trickle_prob=1.0)[3] for i in range(40)]
    assert "trickle" in kinds and "pour" not in kinds  # every drawn pour became a trickle
    for i in range(6):
        p, style, fx, kind = sample_frame(3, "seen", 900 + i, kind="trickle")
        assert kind == "trickle" and p.pouring
        assert TRICKLE_TILT_DEG[0] <= math.degrees(p.tilt) <= TRICKLE_TILT_DEG[1]
        assert TRICKLE_V0_M_S[0] <= p.v0 <= TRICKLE_V0_M_S[1] and TRICKLE_W0_M[0] <= p.w0 <= TRICKLE_W0_M[1]
        rgb, mask, geo = render_frame(p, style, fx)
        # a thin stream: a few pixels wide over its length (area / visible length)
        n = int((mask > 0).sum())
        rows = int((mask > 0).any(axis=1).sum())
        assert n > 0 and rows > 0 and n / rows < 8, (n, rows)


def test_a_dry_sequence_is_the_same_motion_without_liquid(tmp_path):
    # mid-pour (the hold): the wet sequence pours, the dry one has the same container pose and no liquid
    wet = render_sequence(str(tmp_path / "wet"), seed=2, duration=1.0, rate=4.0, progress=False)
    dry = render_sequence(str(tmp_path / "dry"), seed=2, duration=1.0, rate=4.0, progress=False, dry=True)
    assert any(wet["labels"]) and not any(dry["labels"]) and dry["dry"]
    for i in range(4):
        a = read_matrix_txt(str(tmp_path / "wet" / "frames" / f"{i:06d}_Tobj2cam.txt"))
        b = read_matrix_txt(str(tmp_path / "dry" / "frames" / f"{i:06d}_Tobj2cam.txt"))
        assert np.array_equal(a, b)
