#!/usr/bin/env bash
# The main job on a fresh machine: set up (virtualenv with onnxruntime, no torch), build, and replay
# the shipped sample session (data/sample/session.mcap: a 3 s, 30 Hz synthetic pour) through the
# live code path with the shipped model (models/pourit-lite0.int8.onnx, the int8 quantisation of
# models/pourit-lite0.onnx).
# Writes out/sample_replay.mcap (inputs + outputs, open it in Foxglove), out/sample_feedback.jsonl,
# overlay pictures in out/sample_overlays/ and out/sample_summary.json, and prints the summary.
# Also lifts the real example frames' reference masks to 3D (out/lift_*.json) when
# ../shared/data/pourit-examples is present.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_BUILD_JOBS="${CARGO_BUILD_JOBS:-2}"
bash scripts/setup.sh --no-torch --no-build
cargo build --release -p pourit-cli --quiet
ORT_DYLIB_PATH="$(ls "$PWD"/.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.* | head -n 1)"
export ORT_DYLIB_PATH
mkdir -p out
./target/release/pourit-cli replay data/sample/session.mcap --config data/sample/robot.toml \
  --out out/sample_replay.mcap --jsonl out/sample_feedback.jsonl \
  --overlays out/sample_overlays --summary-json out/sample_summary.json

EX="${POURIT_EXAMPLES:-$(cd .. && pwd)/shared/data/pourit-examples}"
if [ -f "$EX/reference_lift.json" ]; then
  for f in scene1_000248 scene2_000246; do
    ./target/release/pourit-cli lift \
      --mask "$EX/${f}_mask.png" --intrinsics "$EX/${f}_camK.txt" \
      --object-pose "$EX/${f}_Tobj2cam.txt" --hand-eye "$EX/${f}_Tcam2base.txt" \
      --config config/robot.toml --json "out/lift_${f}.json" > /dev/null
  done
  echo "lifted the real example masks: out/lift_scene1_000248.json, out/lift_scene2_000246.json"
fi
