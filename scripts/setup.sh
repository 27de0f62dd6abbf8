#!/usr/bin/env bash
# Sets up everything pourit needs on a fresh machine (toolchains only: Rust via rustup, Python 3.10+):
#   - the project virtualenv .venv (reused when present) with the training package and its extras,
#     the arm package (python/arm) and the simulator package (python/sim);
#   - a release build of the Rust workspace;
#   - with --zenohd: the Zenoh router binary, zenohd 1.10.2 (the version the daemon links), built
#     once with cargo into .tools/bin (git-ignored); the fleet tests then run against it.
# Usage: bash scripts/setup.sh [--no-torch] [--no-build] [--zenohd]
#   --no-torch  skip PyTorch (~5.6 GB with its CUDA libraries; needed for training and its tests)
#   --no-build  skip the cargo build
#   --zenohd    build zenohd into .tools/bin (skipped when .tools/bin/zenohd is already 1.10.2);
#               TCP, TLS and usrpwd only (no plugins, QUIC, WebSocket, shared memory): the fleet's
#               transports, a shorter build than the default features
set -euo pipefail
cd "$(dirname "$0")/.."

torch=1
build=1
zenohd=0
for a in "$@"; do
  case "$a" in
    --no-torch) torch=0 ;;
    --no-build) build=0 ;;
    --zenohd) zenohd=1 ;;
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
echo "== installing python/arm[test] into .venv (the arm's command gate, docs/arm.md; python/sim needs it)"
"$VPY" -m pip install --quiet -e "python/arm[test]"
echo "== installing python/sim[test] into .venv (the closed-loop simulator, docs/sim.md)"
"$VPY" -m pip install --quiet -e "python/sim[test]"

if [ "$build" = 1 ]; then
  echo "== cargo build --release"
  cargo build --release --workspace --quiet
fi
ZENOHD_VERSION=1.10.2
if [ "$zenohd" = 1 ]; then
  if [ -x .tools/bin/zenohd ] && .tools/bin/zenohd --version 2>/dev/null | grep -q "v$ZENOHD_VERSION"; then
    echo "== zenohd $ZENOHD_VERSION already in .tools/bin"
  else
    echo "== cargo install zenohd $ZENOHD_VERSION into .tools (once; ~20 min on 2 cores)"
    cargo install zenohd --version "$ZENOHD_VERSION" --locked --root .tools --quiet \
      --no-default-features --features zenoh/transport_tcp,zenoh/transport_tls,zenoh/auth_usrpwd
  fi
fi
echo "== setup done"
