#!/usr/bin/env bash
# Replay speed: the median x real time of ROUNDS replays of SESSION with the main job's outputs
# (MCAP with pictures, JSON lines, overlay pictures), for each pourit-cli binary given, the
# binaries alternated round by round so that machine noise falls on all of them alike.
# Usage: bash scripts/bench-replay.sh SESSION ROUNDS CLI [CLI ...]   (extra replay flags: REPLAY_FLAGS)
# Prints the CPU, then one line per binary: its x real time in every round and the median.
set -euo pipefail
cd "$(dirname "$0")/.."
session="$1"; rounds="$2"; shift 2
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(ls "$PWD"/.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.* | head -n 1)}"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ //'); $(nproc) cores; $(grep -o -m1 'avx512_vnni' /proc/cpuinfo || echo 'no avx512_vnni'); $(grep -o -m1 'amx_int8' /proc/cpuinfo || echo 'no amx')"
declare -A runs
for ((r = 0; r < rounds; r++)); do
  i=0
  for cli in "$@"; do
    # shellcheck disable=SC2086
    "$cli" replay "$session" --config data/sample/robot.toml --out "$tmp/o.mcap" --jsonl "$tmp/o.jsonl" \
      --overlays "$tmp/ov" --summary-json "$tmp/s.json" ${REPLAY_FLAGS:-} > /dev/null 2>&1
    x="$(.venv/bin/python -c "import json; print(round(json.load(open('$tmp/s.json'))['x_real_time'], 2))")"
    runs[$i]="${runs[$i]:-} $x"
    i=$((i + 1))
  done
done
i=0
for cli in "$@"; do
  echo "$cli:${runs[$i]} median $(echo "${runs[$i]}" | tr ' ' '\n' | grep . | sort -n | awk '{a[NR]=$1} END {print (NR % 2) ? a[(NR + 1) / 2] : (a[NR / 2] + a[NR / 2 + 1]) / 2}')"
  i=$((i + 1))
done
