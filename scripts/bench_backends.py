"""CPU inference back ends side by side on the shipped models: latency and parity, one run.

Every back end that imports here is timed on the same network inputs (the real example frames'
ROI crops, as the daemon preprocesses them, and the sample session's frames letterboxed), for
fp32 and int8 and each thread count, in alternated rounds: per thread count, every (back end,
precision) runs a block of ``--block`` timed inferences after 2 untimed ones, round after round,
so a shared machine's load reaches all alike. Figures are printed as they are measured, with the
CPU named. Back ends:

* ``onnxruntime``: ONNX Runtime's CPU execution provider (what the daemon runs, through ``ort``);
* ``openvino``: OpenVINO's CPU plugin reading the same ONNX files (``pip install openvino``;
  inference precision pinned to f32 so that fp32 stays fp32 on CPUs with bf16/AMX);
* ONNX Runtime's XNNPACK provider is listed when the installed wheel has it (PyPI's does not).

Parity against ONNX Runtime fp32 on the same input: max |cam| difference, the logit's difference,
and the IoU of the mask the daemon would cut (``pourit.cam_postprocess``: bilinear upsample to
S x S, ReLU, min-max, x (logit > 0), then >= ``pourit.default_sigma``).

Usage: .venv/bin/python scripts/bench_backends.py [--threads 1,2] [--rounds 10] [--block 10]
       [--fp32 models/pourit-lite0.onnx] [--int8 models/pourit-lite0.int8.onnx] [--model NAME=PATH ...]
       [--out out/bench-backends]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_inference import load_frames, network_inputs  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def cpu_name() -> str:
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return "unknown CPU"
    model = next((l.split(":", 1)[1].strip() for l in info.splitlines() if l.startswith("model name")), "unknown CPU")
    flags = set(next((l.split(":", 1)[1].split() for l in info.splitlines() if l.startswith("flags")), []))
    isa = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "no AVX2"
    vnni = " VNNI" if flags & {"avx512_vnni", "avx_vnni"} else ""
    amx = " AMX" if "amx_tile" in flags else ""
    return f"{model} ({isa}{vnni}{amx}, {os.cpu_count()} cores)"


def metadata(path: str) -> dict:
    import onnx

    return {p.key: p.value for p in onnx.load(path, load_external_data=False).metadata_props}


class OrtRunner:
    def __init__(self, path: str, threads: int, provider: str = "CPUExecutionProvider"):
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        self.s = ort.InferenceSession(path, so, providers=[provider])

    def __call__(self, x):
        cam, logit = self.s.run(["cam", "logit"], {"image": x})
        return cam, logit


class OpenVinoRunner:
    def __init__(self, path: str, threads: int):
        import openvino as ov

        core = ov.Core()
        model = core.read_model(path)
        self.c = core.compile_model(model, "CPU", {"INFERENCE_NUM_THREADS": threads, "PERFORMANCE_HINT": "LATENCY",
                                                   "NUM_STREAMS": 1, "INFERENCE_PRECISION_HINT": "f32"})
        self.req = self.c.create_infer_request()
        self.outs = {o.get_any_name(): o for o in self.c.outputs}

    def __call__(self, x):
        r = self.req.infer({"image": x})
        return np.asarray(r[self.outs["cam"]]), np.asarray(r[self.outs["logit"]])


def backends() -> dict:
    """Back end name -> constructor(path, threads), for those that import here."""
    out = {"onnxruntime": lambda p, t: OrtRunner(p, t)}
    try:
        import onnxruntime as ort

        if "XnnpackExecutionProvider" in ort.get_available_providers():
            out["onnxruntime-xnnpack"] = lambda p, t: OrtRunner(p, t, "XnnpackExecutionProvider")
    except ImportError:
        pass
    try:
        import openvino  # noqa: F401

        out["openvino"] = lambda p, t: OpenVinoRunner(p, t)
    except ImportError:
        print("openvino not installed: its rows are left out (pip install openvino)", file=sys.stderr)
    return out


def mask_of(cam: np.ndarray, logit: np.ndarray, size: int, sigma: float) -> np.ndarray:
    from PIL import Image

    c = Image.fromarray(np.asarray(cam, dtype=np.float32)[0, 0], mode="F").resize((size, size), Image.BILINEAR)
    c = np.maximum(np.asarray(c), 0.0)
    c = (c - c.min()) / (c.max() + 1e-5)
    return (c * float(logit.reshape(-1)[0] > 0)) >= sigma


def iou(a: np.ndarray, b: np.ndarray) -> float:
    u = np.logical_or(a, b).sum()
    return 1.0 if u == 0 else float(np.logical_and(a, b).sum() / u)


def sample_inputs(session: Path, size: int, n: int) -> list:
    """Up to ``n`` of the sample session's frames, letterboxed to the network input."""
    import io

    from mcap.reader import make_reader
    from PIL import Image

    from pourit_train.preprocess import crop_resize, letterbox_box, normalize_image

    try:
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    except ImportError:
        return []
    xs = []
    with open(session, "rb") as f:
        for _, _, m in make_reader(f).iter_messages(topics=["/camera/image"]):
            img = CompressedImage()
            img.ParseFromString(m.data)
            rgb = np.asarray(Image.open(io.BytesIO(img.data)).convert("RGB"))
            box = letterbox_box(rgb.shape[1], rgb.shape[0])
            xs.append(np.ascontiguousarray(normalize_image(crop_resize(rgb, box, size, size))[None], dtype=np.float32))
    step = max(1, len(xs) // n)
    return xs[::step][:n]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fp32", default=str(REPO / "models/pourit-lite0.onnx"))
    ap.add_argument("--int8", default=str(REPO / "models/pourit-lite0.int8.onnx"))
    ap.add_argument("--model", action="append", default=[], metavar="NAME=PATH",
                    help="another model timed in the same rounds (same input size), e.g. a candidate "
                         "default; its parity row is against --fp32 (agreement with the reference model)")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--block", type=int, default=10)
    ap.add_argument("--examples", default=os.environ.get("POURIT_EXAMPLES", str(REPO.parent / "shared/data/pourit-examples")))
    ap.add_argument("--session", default=str(REPO / "data/sample/session.mcap"))
    ap.add_argument("--sample-frames", type=int, default=12)
    ap.add_argument("--out", default=str(REPO / "out/bench-backends"))
    a = ap.parse_args()

    meta = metadata(a.fp32)
    size = int(meta["pourit.input_size"].split("x")[0])
    sigma = float(meta.get("pourit.default_sigma", "0.7"))
    roi = {"half_extent": float(meta.get("pourit.roi_half_extent_m", 0.08)), "lam": float(meta.get("pourit.roi_lambda", 1.4)),
           "forward": float(meta.get("pourit.roi_forward_m", 0.06)), "drop": float(meta.get("pourit.roi_drop_m", 0.06))}
    frames = load_frames([a.examples]) if os.path.isdir(a.examples) else []
    inputs = network_inputs(frames, size, "roi", roi) if frames else []
    inputs += sample_inputs(Path(a.session), size, a.sample_frames)
    if not inputs:
        print("no frames (real examples or the sample session)", file=sys.stderr)
        return 2
    cpu = cpu_name()
    models = {"fp32": a.fp32, "int8": a.int8}
    for spec in a.model:
        name, sep, path = spec.partition("=")
        if not sep or not name or "/" in name or not os.path.isfile(path):
            print(f"--model {spec!r}: expected NAME=PATH of an existing file (NAME without '/')", file=sys.stderr)
            return 2
        models[name] = path
    makers = backends()
    print(f"== {cpu}; {len(inputs)} network inputs ({len(frames)} real frames' ROI crops, the rest the sample's frames); "
          f"back ends {', '.join(makers)}; rounds {a.rounds} x {a.block} runs", flush=True)
    report = {"cpu": cpu, "inputs": len(inputs), "rounds": a.rounds, "block": a.block, "timing": {}, "parity": {}}

    # Parity first (one thread; results do not depend on the thread count here).
    ref = OrtRunner(a.fp32, 1)
    refs = [ref(x) for x in inputs]
    for be, make in makers.items():
        for prec, path in models.items():
            r = make(path, 1)
            d_cam, d_logit, ious = [], [], []
            for x, (rc, rl) in zip(inputs, refs):
                c, lg = r(x)
                d_cam.append(float(np.max(np.abs(c - rc)) / (np.max(np.abs(rc)) + 1e-12)))
                d_logit.append(float(np.abs(lg - rl).max()))
                ious.append(iou(mask_of(c, lg, size, sigma), mask_of(rc, rl, size, sigma)))
            p = {"cam_max_rel_diff": max(d_cam), "logit_max_abs_diff": max(d_logit), "mask_iou_min": min(ious), "mask_iou_mean": float(np.mean(ious))}
            report["parity"][f"{be}/{prec}"] = p
            print(f"parity {be:>20} {prec}: mask IoU vs onnxruntime fp32 mean {p['mask_iou_mean']:.4f} min {p['mask_iou_min']:.4f}, "
                  f"cam max rel diff {p['cam_max_rel_diff']:.2e}, logit max diff {p['logit_max_abs_diff']:.2e}", flush=True)
            del r

    for th in [int(t) for t in a.threads.split(",")]:
        runners = {f"{be}/{prec}": make(path, th) for be, make in makers.items() for prec, path in models.items()}
        for r in runners.values():
            for x in inputs * 2:
                r(x)
        times = {k: [] for k in runners}
        k = 0
        for rnd in range(a.rounds):
            for name, r in runners.items():
                for _ in range(2):
                    r(inputs[0])
                for j in range(a.block):
                    x = inputs[(k + j) % len(inputs)]
                    t0 = time.perf_counter()
                    r(x)
                    times[name].append((time.perf_counter() - t0) * 1e3)
            k += a.block
            line = ", ".join(f"{n} {np.median(v):.2f}" for n, v in times.items())
            print(f"threads {th} round {rnd + 1}/{a.rounds}: median ms so far: {line}", flush=True)
        report["timing"][str(th)] = {n: {"median_ms": float(np.median(v)), "p99_ms": float(np.percentile(v, 99)), "runs": len(v)} for n, v in times.items()}
        del runners

    os.makedirs(a.out, exist_ok=True)
    Path(a.out, "backends.json").write_text(json.dumps(report, indent=2) + "\n")
    md = [f"CPU: {cpu}; {report['inputs']} inputs; {a.rounds} alternated rounds of {a.block} runs per row and thread count.", "",
          "| back end | model | " + " | ".join(f"{t} thread{'s' if t != '1' else ''}: median / p99 (ms)" for t in report["timing"]) +
          " | mask IoU vs ORT fp32 mean / min | cam max rel diff |",
          "|---|---|" + "---|" * len(report["timing"]) + "---|---|"]
    for name in report["parity"]:
        be, prec = name.split("/")
        cells = [f"{report['timing'][t][name]['median_ms']:.2f} / {report['timing'][t][name]['p99_ms']:.2f}" for t in report["timing"]]
        p = report["parity"][name]
        md.append(f"| {be} | {prec} | " + " | ".join(cells) + f" | {p['mask_iou_mean']:.4f} / {p['mask_iou_min']:.4f} | {p['cam_max_rel_diff']:.1e} |")
    Path(a.out, "backends.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
