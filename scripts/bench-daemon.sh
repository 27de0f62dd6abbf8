#!/usr/bin/env bash
# pourit-daemon on loopback: transport overhead (image published -> feedback received, minus the
# daemon's own receive-to-publish time) at 30 Hz, and a soak with the daemon's resident memory
# sampled every 5 s. Usage: bash scripts/bench-daemon.sh [SECONDS]   (default 60; the soak goal is 600);
# POURIT_BENCH_RATE=0.5 publishes at 15 Hz (the daemon then keeps up: overhead without CPU saturation);
# POURIT_BENCH_RATE=2 publishes at 60 Hz. POURIT_MODEL, POURIT_THREADS (default: the config's
# model.intra_threads) and POURIT_CONFIG (default data/sample/robot.toml) choose the set-up.
# Results: out/bench-daemon/{overhead.json,rss.tsv,status.json,summary.json}.
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_RUN="${1:-60}"
MODEL="${POURIT_MODEL:-models/pourit-lite0.int8.onnx}"
[ -f "$MODEL" ] || { echo "model $MODEL not found (set POURIT_MODEL)" >&2; exit 2; }
if [ -z "${ORT_DYLIB_PATH:-}" ]; then
  ORT_DYLIB_PATH="$(ls "$PWD"/.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.* | head -n 1)"
  export ORT_DYLIB_PATH
fi
export CARGO_BUILD_JOBS="${CARGO_BUILD_JOBS:-2}"
cargo build --release --quiet -p pourit-daemon -p pourit-cli
BIN=target/release
OUT=out/bench-daemon
mkdir -p "$OUT"
PORT="${POURIT_BENCH_PORT:-17481}"
EP="tcp/127.0.0.1:$PORT"
POURIT_LOG=warn "$BIN/pourit-daemon" --config "${POURIT_CONFIG:-data/sample/robot.toml}" --model "$MODEL" --listen "$EP" --no-multicast-scouting \
  ${POURIT_THREADS:+--threads "$POURIT_THREADS"} 2> "$OUT/daemon.log" &
DPID=$!
trap 'kill -TERM $DPID 2>/dev/null || true' EXIT
sleep 2
: > "$OUT/rss.tsv"
( t0=$(date +%s)
  while kill -0 "$DPID" 2>/dev/null; do
    rss=$(awk '/^VmRSS/ {print $2}' "/proc/$DPID/status" 2>/dev/null || true)
    [ -n "$rss" ] && printf '%s\t%s\n' "$(( $(date +%s) - t0 ))" "$rss" >> "$OUT/rss.tsv"
    sleep 5
  done ) &
SPID=$!
"$BIN/pourit-cli" publish data/sample/session.mcap --loop --rate "${POURIT_BENCH_RATE:-1}" --duration "$SECONDS_RUN" --connect "$EP" --no-multicast-scouting \
  --measure --measure-json "$OUT/overhead.json" > /dev/null
"$BIN/pourit-cli" status --connect "$EP" --no-multicast-scouting > "$OUT/status.json"
kill -TERM "$DPID"
wait "$DPID"
trap - EXIT
kill "$SPID" 2>/dev/null || true
python3 - "$OUT" <<'PY'
import json, sys
out = sys.argv[1]
o = json.load(open(f"{out}/overhead.json"))
st = json.load(open(f"{out}/status.json"))["daemons"][0]["status"]
rss = [tuple(map(float, l.split())) for l in open(f"{out}/rss.tsv") if l.strip()]
kb = [r for _, r in rss]
half = kb[len(kb) // 2:] or kb
s = {
    "seconds": rss[-1][0] if rss else 0,
    "images_published": o["images_published"], "rate_hz": round(o["rate_hz"], 2),
    "frames": st["frames"], "bad_messages": st["bad_messages"], "record_dropped": st["record_dropped"],
    "transport_overhead_ms": o["transport_overhead_ms"], "published_to_feedback_ms": o["published_to_feedback_ms"], "daemon_ms": o["daemon_ms"],
    "rss_mb": {"samples": len(kb), "first": kb[0] / 1024 if kb else None, "max": max(kb) / 1024 if kb else None, "last": kb[-1] / 1024 if kb else None,
               "second_half_min": min(half) / 1024 if half else None, "second_half_max": max(half) / 1024 if half else None},
}
json.dump(s, open(f"{out}/summary.json", "w"), indent=2)
print(json.dumps(s, indent=2))
PY
