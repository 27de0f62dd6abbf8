#!/usr/bin/env bash
# The long run of the seeded mutation fuzzers (CI runs a few thousand cases of each inside
# `cargo test`): the session reader and every input decoder (plain, zstd and lz4 sessions), the
# image and oracle-mask decode path, the config loader, the pipeline's mask path and the ROS 2 CDR
# decoders of every pourit-ros2 message type and a rosbag2 through the robot cell, under a
# 1 GB address-space limit so an unbounded allocation is an abort that fails the run.
#
#   bash scripts/fuzz.sh            # 1,000,000 cases per target
#   CASES=20000 bash scripts/fuzz.sh
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_BUILD_JOBS="${CARGO_BUILD_JOBS:-2}"
CASES="${CASES:-1000000}"
for target in pourit-session:mutation pourit-runtime:mutation pourit-ros2:mutation pourit-ros2:bag_mutation; do
  crate=${target%%:*} test=${target##*:}
  bin=$(cargo test --release -p "$crate" --test "$test" --no-run --message-format=json 2>/dev/null \
    | python3 -c 'import json,sys; t=sys.argv[1]; print([m["executable"] for m in map(json.loads, sys.stdin) if m.get("executable") and m.get("target",{}).get("name")==t][-1])' "$test")
  echo "== $crate $test: $CASES cases per target ($bin)"
  ( ulimit -v 1000000; POURIT_FUZZ_CASES="$CASES" /usr/bin/time -f "   peak RSS %M kB, %e s" "$bin" --quiet )
done
