"""Sessions (docs/session-format.md) and `pourit-cli replay`, checked from outside the Rust code:

* the Python `mcap` reader with `mcap-protobuf-support` decodes every message of every file the
  CLI writes (an independent reader, with the schemas stored in the files);
* replay output is byte-identical across runs; across ONNX Runtime thread counts the feedback is
  compared field by field (see test_thread_counts for what holds);
* replayed feedback against the renderer's ground truth of the sample pour, and against the
  committed golden feedback;
* bad input, each case: truncated files, corrupt image payload, wrong schema, missing
  calibration, missing and NaN poses, non-monotonic timestamps, garbage; SIGINT mid-replay.

Bad sessions are written here with the Python `mcap` writer and the Foxglove protobuf classes
(not with pourit's writer). Replay runs the release binary POURIT_CLI_RELEASE (scripts/test.sh
builds it; missing: skip, or fail under POURIT_REQUIRE_RUST=1): the debug build is ~6x slower.
"""
from __future__ import annotations

import glob
import hashlib
import io
import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from rust_tools import REPO, binary, ort_library

SAMPLE = REPO / "data/sample"

mcap_reader = pytest.importorskip("mcap.reader")
mcap_writer = pytest.importorskip("mcap.writer")
mcap_protobuf = pytest.importorskip("mcap_protobuf.decoder")
fox = pytest.importorskip("foxglove_schemas_protobuf.FrameTransform_pb2")
fox_img = pytest.importorskip("foxglove_schemas_protobuf.CompressedImage_pb2")
fox_raw = pytest.importorskip("foxglove_schemas_protobuf.RawImage_pb2")

FORMAT_TOPICS = {
    "/camera/image": "foxglove.CompressedImage",
    "/camera/calibration": "foxglove.CameraCalibration",
    "/tf/base_from_camera": "foxglove.FrameTransform",
    "/pose/camera_from_source": "foxglove.FrameTransform",
    "/pose/camera_from_target": "foxglove.FrameTransform",
    "/ground_truth": "pourit.v1.GroundTruth",
    "/pourit/mask": "foxglove.CompressedImage",
    "/pourit/cam": "foxglove.CompressedImage",
    "/pourit/overlay": "foxglove.ImageAnnotations",
    "/pourit/scene": "foxglove.SceneUpdate",
    "/pourit/feedback": "pourit.v1.Feedback",
    "/pourit/command": "pourit.v1.Command",
}


@pytest.fixture(scope="module")
def cli() -> Path:
    return binary("POURIT_CLI_RELEASE", "release pourit-cli binary")


def run(cli: Path, *args, timeout=300) -> subprocess.CompletedProcess:
    env = dict(os.environ, ORT_DYLIB_PATH=ort_library())
    return subprocess.run([str(cli), *map(str, args)], capture_output=True, text=True, env=env, timeout=timeout)


def replay(cli, model, session, tmp: Path, *extra, name="r"):
    out, jl = tmp / f"{name}.mcap", tmp / f"{name}.jsonl"
    r = run(cli, "replay", session, "--model", model, "--out", out, "--jsonl", jl, "--summary-json", tmp / f"{name}.summary.json", *extra)
    return r, out, jl


def read_decoded(path: Path):
    """Every message decoded by the independent reader: [(topic, schema name, log_time, proto)]."""
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[mcap_protobuf.DecoderFactory()])
        return [(c.topic, s.name, m.log_time, p) for s, c, m, p in reader.iter_decoded_messages()]


def read_raw(path: Path):
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        msgs = [(s, c, m) for s, c, m in reader.iter_messages(log_time_order=False)]
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return msgs, meta


def jsonl(path: Path):
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


# ---------------------------------------------------------------------------------------------
# The committed sample and its replay.

@pytest.fixture(scope="module")
def sample_replay(cli, model, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("replay")
    r, out, jl = replay(cli, model, SAMPLE / "session.mcap", tmp, "--threads", "1", name="a")
    assert r.returncode == 0, r.stderr
    return tmp, r, out, jl


def test_descriptor_matches_proto():
    pytest.importorskip("grpc_tools")
    r = subprocess.run([os.sys.executable, str(REPO / "scripts/gen-proto-descriptor.py"), "--check"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_sample_session_inputs_decode_independently():
    msgs = read_decoded(SAMPLE / "session.mcap")
    topics = {}
    for topic, schema, _, _ in msgs:
        assert FORMAT_TOPICS[topic] == schema
        topics[topic] = topics.get(topic, 0) + 1
    assert topics["/camera/image"] == 90 and topics["/pose/camera_from_source"] == 90 and topics["/camera/calibration"] == 1
    _, meta = read_raw(SAMPLE / "session.mcap")
    assert meta["pourit"]["session_format"] == "1"
    assert "[camera]" in meta["pourit.config"]["robot.toml"]
    assert (SAMPLE / "session.mcap").stat().st_size <= 4_000_000
    # Calibration and poses in the file are the render's (ground truth from the scene files).
    gt = jsonl(SAMPLE / "ground_truth.jsonl")
    stamps = [m[2] for m in msgs if m[0] == "/camera/image"]
    assert stamps == [g["stamp_ns"] for g in gt]
    img = next(m[3] for m in msgs if m[0] == "/camera/image")
    assert img.format == "jpeg" and img.frame_id == "camera" and img.timestamp.ToNanoseconds() == 0


def test_every_output_message_decodes(sample_replay):
    tmp, r, out, jl = sample_replay
    msgs = read_decoded(out)
    counts = {}
    for topic, schema, log_time, p in msgs:
        assert FORMAT_TOPICS[topic] == schema, topic
        counts[topic] = counts.get(topic, 0) + 1
    for t in ("/pourit/mask", "/pourit/cam", "/pourit/overlay", "/pourit/scene", "/pourit/feedback", "/camera/image"):
        assert counts[t] == 90, (t, counts)
    # One command per frame, and the watchdog's HOLDs (no_feedback before the first valid frame,
    # stale_feedback in the pour's gaps), ticking on the session's clock as the daemon would.
    summary = json.loads((tmp / "a.summary.json").read_text())
    watchdog = [p for t, _, _, p in msgs if t == "/pourit/command" and p.hold_reason in (1, 2)]
    assert len(watchdog) == sum(summary["watchdog_holds"].values()) > 0, summary["watchdog_holds"]
    assert counts["/pourit/command"] == 90 + len(watchdog), counts
    assert all(p.mode == 2 and p.velocity_base_xy.x == 0 and p.velocity_base_xy.y == 0 for p in watchdog)
    # The protobuf feedback equals the JSON lines (independent decoding of pourit.v1.Feedback).
    lines = jsonl(jl)
    fbs = [p for t, _, _, p in msgs if t == "/pourit/feedback"]
    for pb, line in zip(fbs, lines):
        f = line["feedback"]
        assert pb.stamp_ns == f["stamp_ns"] and pb.valid == f["valid"] and pb.frame_id == "base"
        assert pb.mask_pixels == f["mask_pixels"]
        if f["landing_point_base"] is None:
            assert not pb.HasField("landing_point_base")
        else:
            assert [pb.landing_point_base.x, pb.landing_point_base.y, pb.landing_point_base.z] == f["landing_point_base"]
        if f["distance_m"] is None:
            assert not pb.HasField("distance_m")
        else:
            assert pb.distance_m == f["distance_m"]
    cmds = [p for t, _, _, p in msgs if t == "/pourit/command" and p.hold_reason not in (1, 2)]
    assert len(cmds) == len(lines) == 90
    for pb, line in zip(cmds, lines):
        assert pb.stamp_ns == line["stamp_ns"]
        c = line["command"]
        assert (pb.mode == 2) == (c["mode"] == "hold")
        assert [pb.velocity_base_xy.x, pb.velocity_base_xy.y] == c["velocity_base_xy"]
    _, meta = read_raw(out)
    assert meta["pourit"]["producer"] == "pourit-cli replay" and meta["pourit.model"]["pourit.format_version"] == "1"
    # Mask pictures are the mask pixel counts of the feedback.
    from PIL import Image
    masks = [p for t, _, _, p in msgs if t == "/pourit/mask"]
    for pb, line in list(zip(masks, lines))[::15]:
        m = Image.open(io.BytesIO(pb.data))
        assert sum(1 for v in m.get_flattened_data() if v) == line["feedback"]["mask_pixels"]


def test_replay_is_byte_identical(cli, model, sample_replay):
    tmp, _, out, jl = sample_replay
    r, out2, jl2 = replay(cli, model, SAMPLE / "session.mcap", tmp, "--threads", "1", name="b")
    assert r.returncode == 0, r.stderr
    assert out.read_bytes() == out2.read_bytes()
    assert jl.read_bytes() == jl2.read_bytes()


def _numbers(x, prefix=""):
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _numbers(v, f"{prefix}.{k}")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from _numbers(v, f"{prefix}[{i}]")
    else:
        yield prefix, x


def compare_feedback(a: list, b: list, tol: float):
    """Largest numeric difference; every non-numeric field (validity, reasons, modes) equal."""
    assert len(a) == len(b)
    worst = 0.0
    for la, lb in zip(a, b):
        na, nb = dict(_numbers(la)), dict(_numbers(lb))
        assert na.keys() == nb.keys()
        for k in na:
            va, vb = na[k], nb[k]
            if isinstance(va, float) or isinstance(vb, float):
                assert isinstance(vb, (int, float)) and isinstance(va, (int, float)), k
                worst = max(worst, abs(va - vb))
                assert abs(va - vb) <= tol, (k, va, vb)
            else:
                assert va == vb, (k, va, vb)
    return worst


def test_thread_counts(cli, model, sample_replay):
    """ONNX Runtime with 1 and 2 intra-op threads. Asserted: every validity flag, reason, hold and
    mask pixel count equal, float fields within 1e-6 (parallel reductions in the network may
    round differently, and a CAM value at the threshold could flip a pixel, so exact equality is
    not promised). Measured on the sample with the test model: identical (largest difference 0)."""
    tmp, _, _, jl = sample_replay
    r, _, jl2 = replay(cli, model, SAMPLE / "session.mcap", tmp, "--threads", "2", name="t2")
    assert r.returncode == 0, r.stderr
    worst = compare_feedback(jsonl(jl), jsonl(jl2), 1e-6)
    print(f"threads 1 vs 2: largest difference {worst:.3g}")


def frame_own_feedback(feedback_cls, payload: bytes) -> bytes | None:
    """A pourit.v1.Feedback payload without what depends on earlier frames: the stream tracker's
    estimate (`track`) cleared; None for predicted feedback, which is the track's, not the
    frame's. Equal for the same frame in any two runs that processed it and did not predict it,
    whatever else they processed."""
    fb = feedback_cls.FromString(payload)
    if fb.landing_model == 4:  # LANDING_MODEL_PREDICTED
        return None
    fb.ClearField("track")
    return fb.SerializeToString()


def landing_errors(lines, gt):
    by_stamp = {g["stamp_ns"]: g for g in gt}
    errs = []
    for line in lines:
        g = by_stamp[line["stamp_ns"]]
        f = line["feedback"]
        if g["pouring"] and g["landing_point_base"] and f["valid"] and f["landing_point_base"] and f.get("landing_model") != "predicted":
            errs.append(math.hypot(f["landing_point_base"][0] - g["landing_point_base"][0], f["landing_point_base"][1] - g["landing_point_base"][1]))
    return sorted(errs)


def test_feedback_against_ground_truth(sample_replay):
    """Replayed landing points against the renderer's true stream crossing of the mouth height.

    Measured with the shipped model (data/sample/golden_model.json, EfficientNet-Lite0): 57 of 59
    pouring frames give observed feedback, with a landing error of median 0.9 mm, p90 2.9 mm (mouth
    radius of the sample target: 33 mm), and none of the 31 frames without liquid does. Bounds:
    >= 90 % of the pouring frames observed, median <= 5 mm, observed feedback on at most 5 % of
    the frames without liquid. With the stream tracked (the default), from the first observed frame
    of the pour to its end every frame is valid, observed or predicted; a frame without liquid is
    never observed, and predicted only within tracking.max_coast_ms (150) of the last observation."""
    tmp, _, _, jl = sample_replay
    lines = jsonl(jl)
    gt = jsonl(SAMPLE / "ground_truth.jsonl")
    errs = landing_errors(lines, gt)
    pouring = sum(g["pouring"] for g in gt)
    assert len(errs) >= 0.9 * pouring, (len(errs), pouring)
    median = errs[len(errs) // 2]
    print(f"landing error vs ground truth: n={len(errs)}/{pouring}, median {median * 1e3:.1f} mm")
    assert median <= 0.005
    by_stamp = {g["stamp_ns"]: g for g in gt}
    dry = [l for l in lines if not by_stamp[l["stamp_ns"]]["pouring"]]
    observed = [l for l in lines if l["feedback"]["valid"] and l["feedback"]["landing_model"] != "predicted"]
    assert sum(1 for l in dry if l in observed) <= 0.05 * len(dry)
    pour = [l for l in lines if by_stamp[l["stamp_ns"]]["pouring"]]
    first_observed = min(l["stamp_ns"] for l in observed)
    gaps = [l["stamp_ns"] for l in pour if l["stamp_ns"] >= first_observed and not l["feedback"]["valid"]]
    assert gaps == [], gaps
    last_observed = None
    for l in lines:
        f = l["feedback"]
        if f["valid"] and f["landing_model"] != "predicted":
            last_observed = l["stamp_ns"]
        elif f["valid"]:
            assert f["track"]["state"] == "predicted" and last_observed is not None
            assert 0 < l["stamp_ns"] - last_observed == f["track"]["since_observation_ns"] <= 150_000_000, l
            if not by_stamp[l["stamp_ns"]]["pouring"]:
                assert f["predicted_from"] == "no_liquid", f
    print(f"pouring frames valid from the first observation on: {sum(l['feedback']['valid'] for l in pour)}/{len(pour)}; "
          f"predicted: {sum(1 for l in lines if l['feedback']['valid'] and l['feedback']['landing_model'] == 'predicted')}")
    # Frames without liquid never produce a valid landing point far from where liquid would fall:
    # every frame before the pour starts holds or reports the stream as missing.
    first_pour = min(g["stamp_ns"] for g in gt if g["pouring"])
    early = [l for l in lines if l["stamp_ns"] < first_pour - 200_000_000]
    assert all(l["command"]["mode"] == "hold" for l in early)
    # The sequence renderer turns the container about one fixed lip point from the first frame on,
    # so the pose-health gate (DeepIM's loss-of-track rule) never fires on the sample.
    assert not [l["stamp_ns"] for l in lines if l["feedback"].get("invalid_reason") == "unhealthy_pose"]


def test_golden_feedback(sample_replay, model):
    golden_model = json.loads((SAMPLE / "golden_model.json").read_text())
    sha = hashlib.sha256(model.read_bytes()).hexdigest()
    if sha != golden_model["sha256"]:
        pytest.skip(f"golden feedback was made with {golden_model['file']} ({golden_model['sha256'][:12]}), not {model.name} ({sha[:12]}): "
                    "regenerate with scripts/make-sample-session.py --golden")
    tmp, _, _, jl = sample_replay
    # Same model and binary inputs: equal up to float formatting across machines (1e-9).
    compare_feedback(jsonl(jl), jsonl(SAMPLE / "golden_feedback.jsonl"), 1e-9)


def test_info_reports_the_sample(cli):
    r = run(cli, "info", SAMPLE / "session.mcap", "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["missing"] == [] and info["session_format"] == "1" and info["valid_inputs"]["images"] == 90


# ---------------------------------------------------------------------------------------------
# Bad input. A 10-frame cut of the sample, rewritten with the Python writer.

def write_session(path: Path, msgs, meta: dict):
    with open(path, "wb") as f:
        w = mcap_writer.Writer(f)
        w.start(profile="", library="pytest")
        schema_ids, channel_ids = {}, {}
        for name, data in meta.items():
            w.add_metadata(name, data)
        for schema, channel, log_time, data in msgs:
            sk = (schema.name, schema.encoding, bytes(schema.data))
            if sk not in schema_ids:
                schema_ids[sk] = w.register_schema(schema.name, schema.encoding, bytes(schema.data))
            ck = (channel.topic, schema_ids[sk])
            if ck not in channel_ids:
                channel_ids[ck] = w.register_channel(channel.topic, "protobuf", schema_ids[sk])
            w.add_message(channel_ids[ck], log_time=log_time, data=bytes(data), publish_time=log_time)
        w.finish()


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    msgs, meta = read_raw(SAMPLE / "session.mcap")
    # Frames 16..25: the pour has started.
    t0, t1 = 16 * 33_333_333, 26 * 33_333_333
    keep = [(s, c, m.log_time, m.data) for s, c, m in msgs if c.topic in ("/camera/calibration", "/tf/base_from_camera") or t0 <= m.log_time < t1]
    tmp = tmp_path_factory.mktemp("bad")
    return tmp, keep, meta


def bad_replay(cli, model, tmp, name, msgs, meta, *extra):
    p = tmp / f"{name}.mcap"
    write_session(p, msgs, meta)
    r, out, jl = replay(cli, model, p, tmp, "--no-images", *extra, name=f"{name}.out")
    summary = json.loads((tmp / f"{name}.out.summary.json").read_text()) if (tmp / f"{name}.out.summary.json").exists() else None
    if out.exists():
        read_decoded(out)  # always valid
    return r, summary, jl


def test_short_session_is_fine(cli, model, short):
    tmp, msgs, meta = short
    r, s, _ = bad_replay(cli, model, tmp, "ok", msgs, meta)
    assert r.returncode == 0, r.stderr
    assert s["processed"] == 10 and s["skipped"] == {} and s["input_issues"] == {}


def test_truncated_files(cli, model, short):
    tmp, msgs, meta = short
    full = tmp / "full.mcap"
    write_session(full, msgs, meta)
    data = full.read_bytes()
    seen = []
    for i, cut in enumerate([0, 7, 100, len(data) // 5, len(data) // 3, len(data) // 2, 2 * len(data) // 3, len(data) - 200, len(data) - 9, len(data) - 1]):
        p = tmp / f"cut{i}.mcap"
        p.write_bytes(data[:cut])
        r, out, jl = replay(cli, model, p, tmp, "--no-images", name=f"cut{i}.out")
        assert "panicked" not in r.stderr, r.stderr
        if r.returncode == 0:
            s = json.loads((tmp / f"cut{i}.out.summary.json").read_text())
            seen.append(s["processed"])
            read_decoded(out)
            if s["processed"] < 10:
                # A cut inside the data names the damage; one in the summary section loses nothing.
                assert "truncated or corrupt" in r.stderr, r.stderr
        else:
            assert r.returncode == 2 and ("nothing to replay" in r.stderr or "no frame could be processed" in r.stderr), r.stderr
            seen.append(0)
    assert seen[0] == 0 and seen[-1] == 10 and seen == sorted(seen), seen


def test_corrupt_image_payload(cli, model, short):
    tmp, msgs, meta = short
    bad = []
    n = 0
    for s, c, t, d in msgs:
        if c.topic == "/camera/image":
            n += 1
            if n == 3:
                img = fox_img.CompressedImage()
                img.ParseFromString(bytes(d))
                img.data = b"\xff\xd8\xff not really a jpeg"
                d = img.SerializeToString()
        bad.append((s, c, t, d))
    r, s, _ = bad_replay(cli, model, tmp, "corrupt", bad, meta)
    assert r.returncode == 0, r.stderr
    assert s["processed"] == 9 and s["skipped"] == {"corrupt_image": 1}
    assert "cannot decode" in r.stderr


def test_wrong_schema(cli, model, short):
    """A FrameTransform on /camera/image is the wrong schema; a RawImage is a camera image (of the
    wrong size here, so skipped as such)."""
    tmp, msgs, meta = short
    from mcap.records import Schema
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from mcap_protobuf.schema import build_file_descriptor_set
    tf = Schema(id=0, name="foxglove.FrameTransform", encoding="protobuf", data=build_file_descriptor_set(FrameTransform).SerializeToString())
    raw = Schema(id=0, name="foxglove.RawImage", encoding="protobuf", data=build_file_descriptor_set(RawImage).SerializeToString())
    cam_channel = next(c for s, c, t, d in msgs if c.topic == "/camera/image")

    class Ch:
        topic = cam_channel.topic

    stamps = [t for s, c, t, d in msgs if c.topic == "/camera/image"]
    extra = [(tf, Ch, t + 1, FrameTransform(parent_frame_id="camera", child_frame_id="x").SerializeToString()) for t in stamps[:2]]
    extra += [(raw, Ch, t + 2, RawImage(width=2, height=2, encoding="rgb8", step=6, data=b"\0" * 12).SerializeToString()) for t in stamps[2:3]]
    r, s, _ = bad_replay(cli, model, tmp, "schema", msgs + extra, meta)
    assert r.returncode == 0, r.stderr
    assert s["processed"] == 10 and s["input_issues"] == {"wrong_schema": 2}, s
    assert s["skipped"] == {"wrong_image_size": 1}, s
    assert "foxglove.FrameTransform" in r.stderr and "expected foxglove.CompressedImage" in r.stderr


def test_missing_calibration(cli, model, short):
    tmp, msgs, meta = short
    no_cal = [m for m in msgs if m[1].topic != "/camera/calibration"]
    no_cfg = {k: v for k, v in meta.items() if k != "pourit.config"}
    r, s, _ = bad_replay(cli, model, tmp, "nocal", no_cal, no_cfg)
    assert r.returncode == 2, r.stderr
    assert "no frame could be processed" in r.stderr and "no_calibration" in r.stderr and "/camera/calibration" in r.stderr
    assert s["skipped"] == {"no_calibration": 10}
    # A config supplies it: everything is processed.
    r, s, _ = bad_replay(cli, model, tmp, "nocal-cfg", no_cal, no_cfg, "--config", SAMPLE / "robot.toml")
    assert r.returncode == 0 and s["processed"] == 10, r.stderr


def test_missing_and_nan_poses(cli, model, short):
    tmp, msgs, meta = short
    no_src = [m for m in msgs if m[1].topic != "/pose/camera_from_source"]
    r, s, jl = bad_replay(cli, model, tmp, "nosrc", no_src, meta)
    assert r.returncode == 0, r.stderr
    assert s["processed"] == 10 and s["invalid_feedback"] == {"no_source_pose": 10}
    assert all(l["command"]["mode"] == "hold" for l in jsonl(jl))
    nan = []
    for sch, c, t, d in msgs:
        if c.topic == "/pose/camera_from_source" and t >= 20 * 33_333_333:
            ft = fox.FrameTransform()
            ft.ParseFromString(bytes(d))
            ft.translation.x = float("nan")
            d = ft.SerializeToString()
        nan.append((sch, c, t, d))
    r, s, jl = bad_replay(cli, model, tmp, "nan", nan, meta)
    assert r.returncode == 0, r.stderr
    assert s["processed"] == 10 and s["input_issues"] == {"bad_transform": 6}, s
    lines = jsonl(jl)
    # Frames 20..25 pair with the last finite pose (frame 19): 33..200 ms old, stale past 50 ms.
    assert [l["pose_status"] for l in lines[4:]] == ["fresh", "stale", "stale", "stale", "stale", "stale"]
    assert all(l["command"]["mode"] == "hold" for l in lines[5:])
    assert "non-finite" in r.stderr


def test_non_monotonic_timestamps(cli, model, short):
    tmp, msgs, meta = short
    out = []
    n = 0
    for s, c, t, d in msgs:
        if c.topic == "/camera/image":
            n += 1
            if n in (5, 6):
                img = fox_img.CompressedImage()
                img.ParseFromString(bytes(d))
                img.timestamp.FromNanoseconds(16 * 33_333_333)  # back to the first frame's capture time
                d = img.SerializeToString()
        out.append((s, c, t, d))
    r, s, _ = bad_replay(cli, model, tmp, "mono", out, meta)
    assert r.returncode == 0, r.stderr
    assert s["processed"] == 8 and s["skipped"] == {"non_monotonic_image": 2}
    assert "not after the previous image" in r.stderr


def test_garbage_file(cli, model, tmp_path):
    p = tmp_path / "garbage.mcap"
    p.write_bytes(b"this is not an MCAP file at all" * 10)
    r, _, _ = replay(cli, model, p, tmp_path)
    assert r.returncode == 2 and "nothing to replay" in r.stderr and "garbage.mcap" in r.stderr, r.stderr
    r = run(cli, "info", p)
    assert r.returncode == 2 and "not a readable MCAP session" in r.stderr


def test_sigint_leaves_a_valid_file(cli, model, tmp_path):
    out = tmp_path / "int.mcap"
    env = dict(os.environ, ORT_DYLIB_PATH=ort_library())
    proc = subprocess.Popen([str(cli), "replay", str(SAMPLE / "session.mcap"), "--model", str(model), "--threads", "1", "--out", str(out),
                             "--summary-json", str(tmp_path / "int.json")], stderr=subprocess.PIPE, text=True, env=env)
    # Wait until the first chunk of output reached the disk, then interrupt.
    deadline = time.time() + 60
    while time.time() < deadline and (not out.exists() or out.stat().st_size < 1_500_000):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "INTERRUPTED" in err
    msgs = read_decoded(out)
    fb = sum(1 for m in msgs if m[0] == "/pourit/feedback")
    s = json.loads((tmp_path / "int.json").read_text())
    assert s["interrupted"] and 0 < fb == s["processed"] < 90, (fb, s["processed"])
    with open(out, "rb") as f:
        summary = mcap_reader.make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == len(msgs)


def test_make_session_from_real_examples(cli, real_dir, tmp_path):
    out = tmp_path / "real.mcap"
    r = run(cli, "make-session", "--frames", real_dir, "--out", out, "--rate", "5")
    assert r.returncode == 0, r.stderr
    msgs = read_decoded(out)
    imgs = [m for m in msgs if m[0] == "/camera/image"]
    assert len(imgs) == 2 and [m[2] for m in imgs] == [0, 200_000_000]
    assert not any(m[0] == "/pose/camera_from_target" for m in msgs)
    # The calibration is the example's K.
    import numpy as np
    cal = next(m[3] for m in msgs if m[0] == "/camera/calibration")
    K = np.loadtxt(os.path.join(real_dir, "scene1_000248_camK.txt"))
    assert np.allclose(np.array(cal.K).reshape(3, 3), K, atol=0, rtol=0)
    r = run(cli, "info", out)
    assert r.returncode == 0 and "/pose/camera_from_target" in r.stdout and "missing" in r.stdout
    # A missing pose file is named, exit 2.
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in glob.glob(os.path.join(real_dir, "scene1_000248_*")):
        if not f.endswith("_Tobj2cam.txt"):
            os.symlink(f, broken / os.path.basename(f))
    r = run(cli, "make-session", "--frames", broken, "--out", tmp_path / "b.mcap")
    assert r.returncode == 2 and "scene1_000248_Tobj2cam.txt" in r.stderr, r.stderr
    assert not (tmp_path / "b.mcap").exists()
