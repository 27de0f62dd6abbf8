#!/usr/bin/env python3
"""Builds the shipped sample session data/sample/: a short synthetic 30 Hz pour rendered by the
training package's renderer (`pourit-render --sequence`), converted with `pourit-cli make-session`
(JPEG), plus the render's calibration and container geometry as robot.toml and the per-frame
ground truth as JSON lines. The rendered folder is temporary and never committed.

    .venv/bin/python scripts/make-sample-session.py [--seed 1] [--duration 3] [--golden]

--golden also replays the new session with the shipped model (or POURIT_MODEL) and writes
data/sample/golden_feedback.jsonl and golden_model.json (the model's identity), the reference the
tests compare replays against. --golden-only does just that on the committed session (after a new
model ships).
"""
import argparse
import hashlib
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile

REPO = pathlib.Path(__file__).resolve().parent.parent
SAMPLE = REPO / "data/sample"


def fmt_row(r):
    return "[" + ", ".join(repr(float(x)) for x in r) + "]"


def robot_toml(scene: dict) -> str:
    """robot.toml of a rendered sequence: the render's intrinsics and hand-eye, the source neck
    point [0, h_source/2, 0] (renderer object frame: +y = neck axis, origin at the centre) and the
    target mouth centre [0, 0, h_target/2] (target frame: origin at the centre, z = base up) with
    the target's mouth radius."""
    K = scene["camK"]
    w, h = scene["image_size"]
    T = scene["Tcam2base"]
    src, tgt = scene["source"], scene["target"]
    rows = ",\n".join("  " + fmt_row(r) for r in T)
    return f"""# Sample session configuration: written by scripts/make-sample-session.py from the render's
# scene.json (render version {scene.get("render_version")}). Every other key has its default
# (see config/robot.toml for the documented list).

[camera]
fx = {K[0][0]!r}
fy = {K[1][1]!r}
cx = {K[0][2]!r}
cy = {K[1][2]!r}
width = {w}
height = {h}

[hand_eye]
base_from_camera = [
{rows},
]

[source]
# renderer object frame: origin at the container centre, +y = neck axis
neck_point_m = [0.0, {src["height"] / 2!r}, 0.0]

[target]
# renderer target frame: origin at the container centre, z = base up
mouth_center_m = [0.0, 0.0, {tgt["height"] / 2!r}]
mouth_radius_m = {tgt["mouth_radius"]!r}

[model]
path = "../../models/pourit-lite0.int8.onnx"
"""


def crossing(points, z):
    for a, b in zip(points, points[1:]):
        if a[2] >= z > b[2]:
            s = (a[2] - z) / (a[2] - b[2])
            return [a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), z]
    return None


def ground_truth(frames_dir: pathlib.Path):
    """One record per frame: capture time, pouring flag, the true landing point at the mouth's
    height (where the rendered stream centreline crosses it; what pourit's feedback estimates),
    the renderer's own end point of the stream, and the mouth centre (base frame, metres)."""
    out = []
    for p in sorted(frames_dir.glob("*_scene.json")):
        s = json.loads(p.read_text())
        mouth = s["target"]["mouth_centre_base"]
        rec = {"stamp_ns": round(s["timestamp"] * 1e9), "frame": s["name"], "pouring": bool(s["pouring"]),
               "landing_point_base": None, "stream_end_base": None, "stream_end_kind": None,
               "mouth_center_base": mouth, "mouth_radius_m": s["target"]["mouth_radius"]}
        if s["pouring"] and "stream" in s:
            rec["landing_point_base"] = crossing(s["stream"]["points_base"], mouth[2])
            rec["stream_end_base"] = s["stream"]["landing_base"]
            rec["stream_end_kind"] = s["stream"]["landing_kind"]
        out.append(rec)
    return out


def cli() -> str:
    exe = os.environ.get("POURIT_CLI") or str(REPO / "target/release/pourit-cli")
    if not pathlib.Path(exe).is_file():
        subprocess.run(["cargo", "build", "--release", "-p", "pourit-cli", "--quiet"], cwd=REPO, check=True)
    return exe


def model_identity(path: pathlib.Path) -> dict:
    return {"file": path.name, "bytes": path.stat().st_size, "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


def write_golden(exe: str, out: pathlib.Path):
    model = pathlib.Path(os.environ.get("POURIT_MODEL", REPO / "models/pourit-lite0.onnx"))
    subprocess.run([exe, "replay", str(out / "session.mcap"), "--config", str(out / "robot.toml"), "--model", str(model),
                    "--threads", "1", "--jsonl", str(out / "golden_feedback.jsonl")], check=True)
    (out / "golden_model.json").write_text(json.dumps(model_identity(model), indent=1, sort_keys=True) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--target-motion", default="static", choices=["static", "linear"])
    ap.add_argument("--jpeg-quality", type=int, default=85)
    ap.add_argument("--out", default=str(SAMPLE))
    ap.add_argument("--frames", help="use this already rendered sequence folder instead of rendering")
    ap.add_argument("--golden", action="store_true", help="also write golden_feedback.jsonl with the model")
    ap.add_argument("--golden-only", action="store_true", help="only rewrite the golden feedback of the existing session")
    a = ap.parse_args()
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.golden_only:
        write_golden(cli(), out)
        return 0
    tmp = tempfile.mkdtemp(prefix="pourit-sample-")
    try:
        seq = pathlib.Path(a.frames) if a.frames else pathlib.Path(tmp) / "seq"
        if not a.frames:
            subprocess.run([sys.executable, "-m", "pourit_train.render_cli", "--sequence", "--out", str(seq), "--seed", str(a.seed),
                            "--duration", str(a.duration), "--rate", str(a.rate), "--target-motion", a.target_motion,
                            "--no-progress"], check=True)
        frames = seq / "frames"
        first = json.loads(sorted(frames.glob("*_scene.json"))[0].read_text())
        (out / "robot.toml").write_text(robot_toml(first))
        gt = ground_truth(frames)
        (out / "ground_truth.jsonl").write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in gt))
        exe = cli()
        subprocess.run([exe, "make-session", "--frames", str(seq), "--out", str(out / "session.mcap"), "--rate", str(a.rate),
                        "--jpeg-quality", str(a.jpeg_quality), "--config", str(out / "robot.toml")], check=True)
        if a.golden:
            write_golden(exe, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
