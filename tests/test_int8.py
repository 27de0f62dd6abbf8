"""The int8 model (models/pourit-lite0.int8.onnx, static QDQ quantisation of the fp32 model) through
the Rust frame path, judged as the fp32 model is: the sample session against the renderer's
ground truth, and the fp32 replay of the same session.

- >= 90 % of the pouring frames give valid feedback with a landing error median <= 5 mm, and at
  most 5 % of the frames without liquid do (the bounds of test_sessions' ground-truth test);
- its feedback validity agrees with fp32's on >= 95 % of the frames, and its landing points are
  within 3 mm of fp32's (median) where both are valid;
- its output is byte-identical across runs and across --jobs.
"""
from __future__ import annotations

import math

import pytest

from rust_tools import REPO, require
from test_sessions import SAMPLE, cli, jsonl, landing_errors, replay  # noqa: F401  (cli: a fixture)

INT8 = REPO / "models/pourit-lite0.int8.onnx"


@pytest.fixture(scope="module")
def runs(cli, model, tmp_path_factory):
    require("int8 model", INT8)
    tmp = tmp_path_factory.mktemp("int8")
    out = {}
    for name, m, extra in [("fp32", model, ["--threads", "1"]), ("int8", INT8, ["--threads", "1"]), ("int8_b", INT8, ["--threads", "1"]),
                           ("int8_jobs", INT8, ["--threads", "1", "--jobs", "2"])]:
        r, mcap, jl = replay(cli, m, SAMPLE / "session.mcap", tmp, "--no-images", *extra, name=name)
        assert r.returncode == 0, r.stderr
        out[name] = (mcap, jl)
    return out


def test_int8_meets_the_ground_truth_bounds(runs):
    lines = jsonl(runs["int8"][1])
    gt = jsonl(SAMPLE / "ground_truth.jsonl")
    errs = landing_errors(lines, gt)
    pouring = sum(g["pouring"] for g in gt)
    print(f"int8: valid on {len(errs)}/{pouring} pouring frames, median {errs[len(errs) // 2] * 1e3:.1f} mm")
    assert len(errs) >= 0.9 * pouring
    assert errs[len(errs) // 2] <= 0.005
    by_stamp = {g["stamp_ns"]: g for g in gt}
    dry = [x for x in lines if not by_stamp[x["stamp_ns"]]["pouring"]]
    # Observed feedback (the tracker may predict a few frames just after the pour: test_sessions).
    assert sum(x["feedback"]["valid"] and x["feedback"]["landing_model"] != "predicted" for x in dry) <= 0.05 * len(dry)


def test_int8_agrees_with_fp32(runs):
    a, b = jsonl(runs["fp32"][1]), jsonl(runs["int8"][1])
    assert [x["stamp_ns"] for x in a] == [x["stamp_ns"] for x in b]
    same = sum(x["feedback"]["valid"] == y["feedback"]["valid"] for x, y in zip(a, b))
    assert same >= 0.95 * len(a), (same, len(a))
    d = sorted(math.dist(x["feedback"]["landing_point_base"][:2], y["feedback"]["landing_point_base"][:2])
               for x, y in zip(a, b) if x["feedback"]["valid"] and y["feedback"]["valid"] and x["feedback"]["landing_point_base"] and y["feedback"]["landing_point_base"])
    assert d and d[len(d) // 2] <= 0.003, d[len(d) // 2] if d else None


def test_int8_is_deterministic(runs):
    assert runs["int8"][0].read_bytes() == runs["int8_b"][0].read_bytes()
    assert runs["int8"][0].read_bytes() == runs["int8_jobs"][0].read_bytes()
