#!/usr/bin/env bash
# Sets up and runs every test: Rust (cargo test), the Python packages' unit tests
# (python/train/tests, python/arm/tests, python/sim/tests), the end-to-end tests that drive the built binaries (tests/), and the check
# that the committed skeleton fixtures are scikit-image's output. The real example frames are found
# through POURIT_EXAMPLES (default ../shared/data/pourit-examples); with POURIT_REQUIRE_EXAMPLES=1
# their absence is an error instead of a skip (CI sets it).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_BUILD_JOBS="${CARGO_BUILD_JOBS:-2}"
export POURIT_EXAMPLES="${POURIT_EXAMPLES:-$(cd .. && pwd)/shared/data/pourit-examples}"

if [ "${POURIT_REQUIRE_EXAMPLES:-0}" = 1 ] && [ ! -f "$POURIT_EXAMPLES/reference_lift.json" ]; then
  echo "test.sh: real example frames missing at $POURIT_EXAMPLES (POURIT_REQUIRE_EXAMPLES=1)" >&2
  exit 1
fi

bash scripts/setup.sh --no-build --zenohd
VPY=.venv/bin/python

echo "== skeleton fixtures are scikit-image's output"
"$VPY" scripts/gen-skeleton-fixtures.py --check --real "$POURIT_EXAMPLES"

echo "== cargo test"
cargo test --workspace --quiet

echo "== cargo build --release -p pourit-cli -p pourit-daemon (replay and daemon tests use release binaries)"
cargo build --release -p pourit-cli -p pourit-daemon --quiet
export POURIT_CLI_RELEASE="$PWD/target/release/pourit-cli" POURIT_DAEMON_RELEASE="$PWD/target/release/pourit-daemon"

ORT_DYLIB_PATH="$(ls "$PWD"/.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.* | head -n 1)"
export ORT_DYLIB_PATH
export POURIT_CLI="$PWD/target/debug/pourit-cli" POURIT_REQUIRE_RUST=1
# The ROS 2 CDR encoder read back by rosbags (tests/test_ros2_cdr.py); `cargo test` built it.
export POURIT_ROS2_ENCODE="$PWD/target/debug/examples/ros2_encode"
# The Rust arm client (pourit-arm's arm_watch example) as one of the arms of tests/test_link_faults.py.
export POURIT_ARM_WATCH="$PWD/target/debug/examples/arm_watch"

echo "== pytest python/train/tests (unit tests of the Python package)"
"$VPY" -m pytest python/train/tests -q

echo "== pytest python/arm/tests (the arm's command gate: shared vectors, wire decoder against protobuf, client over Zenoh)"
"$VPY" -m pytest python/arm/tests -q

echo "== pytest python/sim/tests (unit tests of the simulator: physics, world, loop, recorder, bench)"
"$VPY" -m pytest python/sim/tests -q

# Link faults on the in-process router only (tests/test_link_faults.py explains why);
# scripts/link-faults.sh runs them on zenohd as well.
export POURIT_LINK_FAULT_ROUTERS="${POURIT_LINK_FAULT_ROUTERS:-engine}"

echo "== pytest tests (end-to-end on the binaries above: sessions, daemon, simulator, parity through target/debug/pourit-cli)"
"$VPY" -m pytest tests -q
