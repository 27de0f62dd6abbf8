#!/usr/bin/env bash
# Post-processing benchmark of one 480x480 frame on the real example frames: Rust (criterion) and
# the NumPy + scikit-image equivalent, in the same run; prints the table for README.md.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_BUILD_JOBS="${CARGO_BUILD_JOBS:-2}"
export POURIT_EXAMPLES="${POURIT_EXAMPLES:-$(cd .. && pwd)/shared/data/pourit-examples}"
[ -x .venv/bin/python ] || bash scripts/setup.sh --no-torch --no-build
# One core for both sides: criterion runs single-threaded; taskset pins it when available.
pin=""
command -v taskset >/dev/null && pin="taskset -c 0"
$pin cargo bench -p pourit-core --bench postprocess -- --noplot
$pin .venv/bin/python scripts/bench_postprocess_report.py "$@"
