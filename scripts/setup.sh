#!/usr/bin/env bash
# Sets up everything pourit needs on a fresh machine (toolchains only: Rust via rustup, Python 3.10+):
#   - the project virtualenv .venv (reused when present) with the training package and its extras,
#     and the simulator package (python/sim);
#   - a release build of the Rust workspace.
# Usage: bash scripts/setup.sh [--no-torch] [--no-build]
#   --no-torch  skip PyTorch (~5.6 GB with its CUDA libraries; needed for training and its tests)
#   --no-build  skip the cargo build
set -euo pipefail
cd "$(dirname "$0")/.."

torch=1
build=1
for a in "$@"; do
  case "$a" in
    --no-torch) torch=0 ;;
    --no-build) build=0 ;;
    *) echo "setup.sh: unknown option $a" >&2; exit 2 ;;
  esac
done

export CARGO_BUILD_JOBS="${CARGO_BUILD_JOBS:-2}"
PY="${PYTHON:-python3}"

if [ ! -x .venv/bin/python ]; then
  echo "== creating .venv"
  "$PY" -m venv .venv
fi
VPY=.venv/bin/python
# setuptools >= 77 is needed by torch and by our pyproject's license field.
"$VPY" -m pip install --quiet --upgrade "pip" "setuptools>=77" "wheel"
extras="reference,test"
if [ "$torch" = 1 ]; then extras="$extras,torch"; fi
echo "== installing python/train[$extras] into .venv"
"$VPY" -m pip install --quiet -e "python/train[$extras]"
echo "== installing python/sim[test] into .venv (the closed-loop simulator, docs/sim.md)"
"$VPY" -m pip install --quiet -e "python/sim[test]"

if [ "$build" = 1 ]; then
  echo "== cargo build --release"
  cargo build --release --workspace --quiet
fi
echo "== setup done"
