#!/usr/bin/env bash
# The main job on a fresh machine: set up, build, and lift the real example frames' reference masks
# to 3D with the container pose and gravity (the offline path of the reference's 3D demo).
# Writes out/lift_<frame>.json and prints the key numbers.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_BUILD_JOBS="${CARGO_BUILD_JOBS:-2}"
EX="${POURIT_EXAMPLES:-$(cd .. && pwd)/shared/data/pourit-examples}"
if [ ! -f "$EX/reference_lift.json" ]; then
  echo "main-job.sh: example frames not found at $EX (set POURIT_EXAMPLES)" >&2
  exit 2
fi
cargo build --release -p pourit-cli --quiet
mkdir -p out
for f in scene1_000248 scene2_000246; do
  ./target/release/pourit-cli lift \
    --mask "$EX/${f}_mask.png" --intrinsics "$EX/${f}_camK.txt" \
    --object-pose "$EX/${f}_Tobj2cam.txt" --hand-eye "$EX/${f}_Tcam2base.txt" \
    --config config/robot.toml --json "out/lift_${f}.json" > /dev/null
  python3 - "$f" "out/lift_${f}.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[2]))
fmt = lambda v: "[" + ", ".join(f"{x:.4f}" for x in v) + "]"
print(f"{sys.argv[1]}: {r['mask_pixels']} mask px, {r['skeleton_pixels']} skeleton px, "
      f"{len(r['polyline']['vertices_px'])} polyline vertices, stream {r['feedback']['stream_length_m']*100:.1f} cm; "
      f"lowest point (base) {fmt(r['lowest_point_base'])} m at pixel {r['lowest_pixel_uv']}")
PY
done
echo "JSON written to out/lift_scene1_000248.json and out/lift_scene2_000246.json"
