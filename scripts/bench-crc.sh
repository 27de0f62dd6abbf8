#!/bin/bash
# The cost of CRC verification: runs `pourit-cli ARGS...` ROUNDS times with verification on and
# with --no-verify-crc, alternated run by run, and prints the median wall time of each
# (docs/benchmarks.md, "Integrity checks: CRC verification cost").
# Usage: bash scripts/bench-crc.sh ROUNDS CLI ARGS...
#   e.g. bash scripts/bench-crc.sh 15 target/release/pourit-cli info /tmp/long30.mcap
set -euo pipefail
rounds=$1 cli=$2
shift 2
out=$(mktemp)
for _ in $(seq "$rounds"); do
  for mode in on off; do
    flag=()
    [ "$mode" = off ] && flag=(--no-verify-crc)
    t0=$(date +%s.%N)
    "$cli" "$@" "${flag[@]}" >/dev/null 2>&1 || { echo "failed: $cli $* ${flag[*]}" >&2; exit 1; }
    t1=$(date +%s.%N)
    echo "$mode $t0 $t1" >>"$out"
  done
done
python3 - "$out" <<'PY'
import statistics, sys
runs = {"on": [], "off": []}
for line in open(sys.argv[1]):
    mode, a, b = line.split()
    runs[mode].append(float(b) - float(a))
for mode, t in runs.items():
    print(f"verify {mode:>3}: median {statistics.median(t) * 1e3:.1f} ms (min {min(t) * 1e3:.1f}, max {max(t) * 1e3:.1f}, n={len(t)})")
print(f"difference of the medians: {(statistics.median(runs['on']) - statistics.median(runs['off'])) * 1e3:+.1f} ms")
PY
rm -f "$out"
