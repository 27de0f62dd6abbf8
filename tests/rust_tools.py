"""Helpers shared by the tests that drive the Rust binaries (parity, sessions, daemon)."""

from __future__ import annotations

import glob
import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def require(what: str, path: Path | None):
    """Skip when a binary or model is missing; fail instead under ``POURIT_REQUIRE_RUST=1`` (CI)."""
    if path is None or not path.exists():
        msg = f"{what} not found ({path})"
        if os.environ.get("POURIT_REQUIRE_RUST") == "1":
            pytest.fail(msg)
        pytest.skip(msg)


def binary(var: str, what: str) -> Path:
    """The prebuilt binary named by the environment variable ``var`` (scripts/test.sh builds and
    exports them; the tests never build Rust). Missing: skip, or fail under ``POURIT_REQUIRE_RUST=1``."""
    value = os.environ.get(var)
    path = Path(value) if value else None
    require(f"{what} from ${var}", path)
    return path


def ort_library() -> str:
    """``ORT_DYLIB_PATH``, else the shared library the ``onnxruntime`` wheel ships."""
    import onnxruntime

    libs = sorted(glob.glob(os.path.join(os.path.dirname(onnxruntime.__file__), "capi", "libonnxruntime.so*")))
    libs = [x for x in libs if "providers" not in x]
    assert libs, "the onnxruntime wheel ships no libonnxruntime.so"
    return os.environ.get("ORT_DYLIB_PATH") or libs[-1]
