"""Benchmark of the Python reference post-processing on the real example frames.

For every ``<frame>_mask.png`` in the examples folder, the 30x30 pseudo-CAM is built from
the mask (``pseudo_cam_from_mask``, 16x16 cells) and ``postprocess_frame`` (resize ->
min-max -> threshold -> component filter -> Zhang-Suen skeleton -> lifting of mask and
skeleton pixels -> lowest point) is timed with ``time.perf_counter``: one warm-up call, then
``--repeats`` timed calls. Runs single-threaded (BLAS / OpenMP thread counts are pinned to
1 before NumPy is imported) so the numbers compare with a single-threaded Rust run.

Output (printed, and written to ``--json`` if given)::

    {"<frame>": {"median_ms": .., "p90_ms": .., "mask_pixels": .., "skeleton_pixels": ..,
                 "lowest_point_base": [x, y, z]}, ...}

Usage::

    python scripts/bench_postprocess.py [--examples DIR] [--repeats 200] [--json OUT]

(scripts/bench-postprocess.sh runs it beside the Rust criterion benchmark.)

``--examples`` defaults to ``$POURIT_EXAMPLES`` or ``<repo>/../shared/data/pourit-examples``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from pourit_train.postprocess import load_example, postprocess_frame, pseudo_cam_from_mask  # noqa: E402


def repo_root() -> Path:
    """The repository root: this script's folder's parent."""
    return Path(__file__).resolve().parents[1]

#: Cell size of the pseudo-CAM (480 / 16 = 30, the stride-16 CAM size).
CELL = 16


def default_examples_dir() -> Path:
    """``$POURIT_EXAMPLES`` if set, else ``<repo>/../shared/data/pourit-examples``."""
    env = os.environ.get("POURIT_EXAMPLES")
    if env:
        return Path(env)
    return (repo_root() / ".." / "shared" / "data" / "pourit-examples").resolve()


def bench_frame(directory: Path, frame: str, repeats: int, **kwargs) -> dict:
    """Time ``postprocess_frame`` on one frame; returns the JSON record for it."""
    ex = load_example(str(directory), frame)
    cam = pseudo_cam_from_mask(ex["mask"], cell=CELL)
    hw = ex["mask"].shape
    args = (cam, hw, ex["K"], ex["camera_from_source"], ex["base_from_camera"])
    result = postprocess_frame(*args, **kwargs)  # warm-up (imports, caches)
    times = np.empty(repeats, dtype=np.float64)
    for i in range(repeats):
        t0 = time.perf_counter()
        postprocess_frame(*args, **kwargs)
        times[i] = time.perf_counter() - t0
    ms = times * 1e3
    return {
        "median_ms": round(float(np.median(ms)), 4),
        "p90_ms": round(float(np.percentile(ms, 90)), 4),
        "mask_pixels": result["mask_pixels"],
        "skeleton_pixels": result["skeleton_pixels"],
        "lowest_point_base": None if result["lowest_point_base"] is None else [round(v, 6) for v in result["lowest_point_base"]],
    }


def main(argv: list[str] | None = None) -> int:
    """Entry point (``python scripts/bench_postprocess.py``)."""
    ap = argparse.ArgumentParser(prog="bench_postprocess.py", description="Time the Python reference post-processing on the real example frames.")
    ap.add_argument("--examples", type=Path, default=None, help="examples folder (default: $POURIT_EXAMPLES or <repo>/../shared/data/pourit-examples)")
    ap.add_argument("--repeats", type=int, default=200, help="timed repetitions per frame (default 200)")
    ap.add_argument("--json", type=Path, default=None, metavar="OUT", help="also write the results to this JSON file")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")

    directory = args.examples if args.examples is not None else default_examples_dir()
    frames = sorted(p.name[: -len("_mask.png")] for p in Path(directory).glob("*_mask.png"))
    if not frames:
        print(f"no *_mask.png frames in {directory}", file=sys.stderr)
        return 2

    results = {frame: bench_frame(Path(directory), frame, args.repeats) for frame in frames}
    text = json.dumps(results, indent=1)
    print(text)
    print(
        f"# python {platform.python_version()}, numpy {np.__version__}, repeats {args.repeats}, cell {CELL}, "
        f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}",
        file=sys.stderr,
    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
