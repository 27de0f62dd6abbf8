#!/usr/bin/env bash
# Runs tests/test_link_faults.py on every router installed here (zenohd from
# `scripts/setup.sh --zenohd` and the in-process engine) and prints the measured figures
# (docs/fleet.md "Link faults"). Needs the release binaries and the debug arm_watch example:
#   cargo build --release -p pourit-cli -p pourit-daemon && cargo build -p pourit-arm --examples
# Usage: bash scripts/link-faults.sh [ROUTERS]    (ROUTERS: "engine,zenohd" (default), "zenohd", ...)
set -euo pipefail
cd "$(dirname "$0")/.."
export POURIT_LINK_FAULT_ROUTERS="${1:-engine,zenohd}"
export POURIT_CLI_RELEASE="$PWD/target/release/pourit-cli" POURIT_DAEMON_RELEASE="$PWD/target/release/pourit-daemon"
export POURIT_ARM_WATCH="$PWD/target/debug/examples/arm_watch" POURIT_REQUIRE_RUST=1
grep -m1 "model name" /proc/cpuinfo; date -u
exec .venv/bin/python -m pytest tests/test_link_faults.py -s -q
