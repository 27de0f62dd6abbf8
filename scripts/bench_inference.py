"""End-to-end latency benchmark of one frame, Rust vs Python, with the physical limit.

In one run, on the same frames (the real example frames + synthetic frames in the same layout),
with the same model and the same thread count:

* Rust: ``pourit-cli bench`` (decode, preprocess, inference through ONNX Runtime, post-processing,
  lift/feedback/control), median and p99 per stage, frames/s;
* Python, onnxruntime: PIL decode, ``pourit_train.preprocess``, onnxruntime, NumPy/scikit-image
  post-processing (``camproc`` + ``postprocess``: upsample, min-max, paste back, threshold,
  components, Zhang-Suen, lifting and lowest point);
* Python, PyTorch eager: the same, with the network run by PyTorch (MiT-B0 of the model's
  architecture; weights do not change the time);
* the roofline: the network's FLOPs (``torch.utils.flop_counter``, 2 FLOPs per multiply-add) and
  this CPU's dense fp32 GEMM rate on the same threads (``torch.mm`` 2048^3, best of several), so
  inference is also a fraction of ``FLOPs / GEMM rate``;
* optionally MiT-B1 at 480x480 (untrained fp32 export) through Rust and onnxruntime;
* precision (``--int8``, default ``models/pourit-lite0.int8.onnx`` when present): fp32 vs int8
  onnxruntime inference of the network alone, batch 1, on the real frames' network inputs (ROI crop
  + normalisation as above), at 1 and 2 threads (``--precision-threads``), the two models timed
  in alternating blocks of 10 runs so that a shared machine's load hits both alike; median and p90 of
  ``--runs`` runs and the ratio int8 / fp32. With it, per precision, this machine's GEMM peak on the
  same threads (2048^3, best of several): fp32 ``torch.mm`` (numpy ``matmul`` without torch; numpy's
  own thread count then), int8 onnxruntime ``MatMulInteger`` (uint8 x int8 -> int32, an
  ``onnx.helper`` graph), bf16 ``torch.mm`` under ``torch.autocast(bfloat16)`` (torch only); the
  model's GFLOP counted from the ONNX graph (Conv / MatMul / Gemm multiply-adds from the inferred
  shapes, 2 FLOP each) and the fraction of each precision's roofline the inference reaches.

Without torch the PyTorch-eager rows, the torch FLOP counter and the bf16 GEMM are skipped; without
the Rust CLI (or with ``--no-rust``) the Rust rows are.

Usage: .venv/bin/python scripts/bench_inference.py [--model models/pourit-lite0.onnx] [--threads 2]
       [--synthetic 6] [--repeats 20] [--b1] [--json out/bench_inference.json]
       [--int8 models/pourit-lite0.int8.onnx] [--precision-threads 1,2] [--runs 100]
       [--precision-only] [--no-rust]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def ort_library() -> str:
    import onnxruntime

    libs = sorted(x for x in glob.glob(os.path.join(os.path.dirname(onnxruntime.__file__), "capi", "libonnxruntime.so*")) if "providers" not in x)
    return libs[-1]


def stats(ms: list[float]) -> dict:
    import numpy as np

    a = np.asarray(ms)
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "mean_ms": float(a.mean())}


def rust_bench(cli: Path, model: Path, dirs: list[str], threads: int, repeats: int) -> dict:
    cmd = [str(cli), "bench", "--model", str(model), "--threads", str(threads), "--repeats", str(repeats), "--frames", *dirs]
    r = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, ORT_DYLIB_PATH=ort_library()))
    if r.returncode != 0:
        sys.exit(f"pourit-cli bench failed: {r.stderr}")
    return json.loads(r.stdout)


def load_frames(dirs: list[str]):
    import numpy as np

    frames = []
    for d in dirs:
        for rgbp in sorted(glob.glob(os.path.join(d, "*_rgb.png"))):
            stem = rgbp[: -len("_rgb.png")]
            if not os.path.exists(stem + "_Tobj2cam.txt"):
                continue
            frames.append({"png": Path(rgbp).read_bytes(), "K": np.loadtxt(stem + "_camK.txt"),
                           "camera_from_source": np.loadtxt(stem + "_Tobj2cam.txt"),
                           "base_from_camera": np.loadtxt(stem + "_Tcam2base.txt")})
    return frames


def python_bench(frames, run_net, size: int, mode: str, roi: dict, repeats: int) -> dict:
    """Times the Python frame path; ``run_net(x) -> (cam, logit)``."""
    import io

    import numpy as np
    from PIL import Image

    from pourit_train import postprocess as pp
    from pourit_train.camproc import normalize_cam
    from pourit_train.preprocess import crop_resize, letterbox_box, normalize_image, paste_back, roi_box

    names = ["decode", "preprocess", "inference", "postprocess", "lift"]
    t = {n: [] for n in names}
    t["total"] = []
    neck = np.array([0.0, 0.10, 0.0])
    for f in frames:
        for rep in range(repeats + 1):
            t0 = time.perf_counter()
            rgb = np.asarray(Image.open(io.BytesIO(f["png"])).convert("RGB"))
            t1 = time.perf_counter()
            H, W = rgb.shape[:2]
            box = roi_box(f["K"], f["camera_from_source"], f["base_from_camera"], size, size, **roi) if mode == "roi" else None
            box = box or letterbox_box(W, H)
            x = normalize_image(crop_resize(rgb, box, size, size))[None]
            t2 = time.perf_counter()
            cam, logit = run_net(x)
            t3 = time.perf_counter()
            c = paste_back(normalize_cam(cam[0, 0], size, size, float(logit[0, 0])), box, W, H)
            m = pp.components(c >= 0.7, 20)
            q = f["camera_from_source"][:3, :3] @ neck + f["camera_from_source"][:3, 3]
            uv = f["K"] @ q
            if m.any():
                m = pp.keep_near(m, (uv[0] / uv[2], uv[1] / uv[2]), 60.0)
            sk = pp.skeleton(m)
            t4 = time.perf_counter()
            if m.any():
                P_cam, P_base = pp.lift(pp.mask_pixels_uv(m), f["K"], f["camera_from_source"], f["base_from_camera"])
                pp.lift(pp.mask_pixels_uv(sk), f["K"], f["camera_from_source"], f["base_from_camera"])
                _ = P_base[np.argmin(P_base[:, 2])]
            t5 = time.perf_counter()
            if rep == 0:
                continue
            for n, a, b in zip(names, [t0, t1, t2, t3, t4], [t1, t2, t3, t4, t5]):
                t[n].append((b - a) * 1e3)
            t["total"].append((t5 - t0) * 1e3)
    out = {n: stats(v) for n, v in t.items()}
    return {"stages": out, "fps_median": 1000.0 / out["total"]["median_ms"]}


def gemm_rate(threads: int) -> float:
    import torch

    torch.set_num_threads(threads)
    n = 2048
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    best = float("inf")
    for _ in range(7):
        t0 = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - t0)
    return 2.0 * n ** 3 / best / 1e9


def _best_seconds(fn, reps: int = 7) -> float:
    fn()
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def gemm_fp32(threads: int, n: int = 2048) -> dict:
    """fp32 GEMM rate (GFLOP/s): ``torch.mm`` on ``threads`` threads, numpy ``matmul`` without torch."""
    import numpy as np

    try:
        import torch
    except ImportError:
        torch = None
    if torch is not None:
        return {"gflops": gemm_rate(threads), "via": "torch.mm", "n": n}
    a = np.random.default_rng(0).standard_normal((n, n), dtype=np.float32)
    b = np.random.default_rng(1).standard_normal((n, n), dtype=np.float32)
    return {"gflops": 2.0 * n ** 3 / _best_seconds(lambda: a @ b) / 1e9, "via": "numpy.matmul (its own thread count)", "n": n}


def gemm_bf16(threads: int, n: int = 2048) -> dict | None:
    """bf16 GEMM rate: ``torch.mm`` under ``torch.autocast("cpu", bfloat16)`` (AMX / AVX512-BF16 when
    oneDNN has them); None without torch."""
    try:
        import torch
    except ImportError:
        return None
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n).bfloat16(), torch.randn(n, n).bfloat16()

    def run():
        with torch.autocast("cpu", dtype=torch.bfloat16):
            torch.mm(a, b)

    return {"gflops": 2.0 * n ** 3 / _best_seconds(run) / 1e9, "via": "torch.mm autocast bfloat16", "n": n}


def gemm_int8(threads: int, n: int = 2048) -> dict:
    """int8 GEMM rate (GOP/s, 2 per multiply-add) of onnxruntime's ``MatMulInteger``: A uint8 (n, n)
    graph input times B int8 (n, n) initializer (as a quantised weight, prepacked by the session),
    int32 out; built with ``onnx.helper``, run with ``threads`` intra-op threads."""
    import numpy as np
    import onnx
    import onnxruntime as ort
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    b = rng.integers(-127, 128, (n, n), dtype=np.int8)
    g = helper.make_graph(
        [helper.make_node("MatMulInteger", ["A", "B", "a_zero", "b_zero"], ["Y"])], "gemm_int8",
        [helper.make_tensor_value_info("A", TensorProto.UINT8, [n, n])],
        [helper.make_tensor_value_info("Y", TensorProto.INT32, [n, n])],
        [numpy_helper.from_array(b, "B"), numpy_helper.from_array(np.array(128, np.uint8), "a_zero"),
         numpy_helper.from_array(np.array(0, np.int8), "b_zero")])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)])
    m.ir_version = 8
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(m.SerializeToString(), so, providers=["CPUExecutionProvider"])
    a = rng.integers(0, 256, (n, n), dtype=np.uint8)
    return {"gflops": 2.0 * n ** 3 / _best_seconds(lambda: sess.run(None, {"A": a})) / 1e9,
            "via": "onnxruntime MatMulInteger u8 x s8", "n": n, "onnx": onnx.__version__}


def graph_gflop(path: str, batch: int = 1) -> dict:
    """GFLOP of one inference counted from the ONNX graph: Conv multiply-adds = output elements x
    (C_in / group) x kernel area, MatMul / Gemm = output elements x K, from ONNX shape inference with
    the batch fixed to ``batch``; 2 FLOP per multiply-add. Works for the fp32 export (weights behind
    Cast + Mul) and the QDQ model (weights behind DequantizeLinear) alike."""
    import numpy as np
    import onnx

    m = onnx.load(path)
    for inp in m.graph.input:
        d = inp.type.tensor_type.shape.dim
        if d and not d[0].dim_value:
            d[0].ClearField("dim_param")
            d[0].dim_value = batch
    m = onnx.shape_inference.infer_shapes(m, data_prop=True)
    shapes = {}
    for v in list(m.graph.value_info) + list(m.graph.input) + list(m.graph.output):
        dims = [d.dim_value if d.HasField("dim_value") else None for d in v.type.tensor_type.shape.dim]
        shapes[v.name] = dims
    for t in m.graph.initializer:
        shapes[t.name] = list(t.dims)
    macs = {"Conv": 0, "MatMul": 0, "Gemm": 0}
    unknown = []
    for n in m.graph.node:
        if n.op_type not in macs:
            continue
        out, w = shapes.get(n.output[0]), shapes.get(n.input[1])
        if not out or not w or None in out or None in w:
            unknown.append(n.name)
            continue
        if n.op_type == "Conv":
            macs["Conv"] += int(np.prod(out)) * int(np.prod(w[1:]))  # w: (C_out, C_in / group, kH, kW)
        elif n.op_type == "MatMul":
            macs["MatMul"] += int(np.prod(out)) * int(w[-2])
        else:
            trans_b = next((a.i for a in n.attribute if a.name == "transB"), 0)
            macs["Gemm"] += int(np.prod(out)) * int(w[1] if trans_b else w[0])
    return {"gflop": 2.0 * sum(macs.values()) / 1e9, "macs": macs, "batch": batch, "uncounted_nodes": unknown}


def precision_bench(models: dict, inputs: list, threads_list: list[int], runs: int, block: int = 10) -> dict:
    """Network-only onnxruntime latency of each model (name -> path), batch 1, cycling over
    ``inputs``. Per thread count the models take turns in blocks of ``block`` timed runs, each block
    after 2 untimed ones (so that the other session's spinning worker threads have gone idle and a
    shared machine's load changes reach both models alike)."""
    import numpy as np
    import onnxruntime as ort

    out = {}
    for th in threads_list:
        sess = {}
        for name, path in models.items():
            so = ort.SessionOptions()
            so.intra_op_num_threads = th
            so.inter_op_num_threads = 1
            sess[name] = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
        t = {name: [] for name in models}
        for name, s in sess.items():
            for x in inputs * 3:
                s.run(["cam", "logit"], {"image": x})
        k = 0
        while min(len(v) for v in t.values()) < runs:
            for name, s in sess.items():
                for _ in range(2):
                    s.run(["cam", "logit"], {"image": inputs[0]})
                for j in range(min(block, runs - len(t[name]))):
                    x = inputs[(k + j) % len(inputs)]
                    t0 = time.perf_counter()
                    s.run(["cam", "logit"], {"image": x})
                    t[name].append((time.perf_counter() - t0) * 1e3)
            k += block
        out[str(th)] = {name: {"median_ms": float(np.median(v)), "p90_ms": float(np.percentile(v, 90)),
                               "min_ms": float(np.min(v)), "runs": len(v)} for name, v in t.items()}
        del sess
    return out


def network_inputs(frames, size: int, mode: str, roi: dict) -> list:
    """The (1,3,S,S) float32 network input of each frame, preprocessed as ``python_bench`` does."""
    import io

    import numpy as np
    from PIL import Image

    from pourit_train.preprocess import crop_resize, letterbox_box, normalize_image, roi_box

    xs = []
    for f in frames:
        rgb = np.asarray(Image.open(io.BytesIO(f["png"])).convert("RGB"))
        H, W = rgb.shape[:2]
        box = roi_box(f["K"], f["camera_from_source"], f["base_from_camera"], size, size, **roi) if mode == "roi" else None
        box = box or letterbox_box(W, H)
        xs.append(np.ascontiguousarray(normalize_image(crop_resize(rgb, box, size, size))[None], dtype=np.float32))
    return xs


def precision_report(a, frames_real, frames_all, size, mode, roi) -> dict:
    """fp32 vs int8 latency, GEMM peaks per precision, graph GFLOP and roofline fractions."""
    threads_list = [int(x) for x in a.precision_threads.split(",") if x.strip()]
    frames = frames_real or frames_all
    inputs = network_inputs(frames, size, mode, roi)
    models = {"fp32": a.model, "int8": a.int8}
    lat = precision_bench(models, inputs, threads_list, a.runs)
    gf = {name: graph_gflop(p) for name, p in models.items()}
    rep = {"models": models, "inputs": "real frames" if frames_real else "synthetic frames (no real frames found)",
           "input_count": len(inputs), "batch": 1, "runs": a.runs, "gflop": gf["fp32"]["gflop"], "graph_count": gf,
           "latency": lat, "ratios": {}, "gemm": {}, "roofline": {}}
    if os.path.exists("/proc/loadavg"):
        rep["loadavg_after_latency"] = open("/proc/loadavg").read().split()[:3]
    for th in threads_list:
        k = str(th)
        l32, l8 = lat[k]["fp32"]["median_ms"], lat[k]["int8"]["median_ms"]
        rep["ratios"][k] = {"int8_over_fp32_median": l8 / l32, "speedup_fp32_over_int8_median": l32 / l8,
                            "int8_over_fp32_p90": lat[k]["int8"]["p90_ms"] / lat[k]["fp32"]["p90_ms"]}
        g = {"fp32": gemm_fp32(th), "int8": gemm_int8(th)}
        b = gemm_bf16(th)
        if b is not None:
            g["bf16"] = b
        rep["gemm"][k] = g
        rf = {}
        for prec, gg in g.items():
            ms = rep["gflop"] / gg["gflops"] * 1e3
            row = {"peak_gflops": gg["gflops"], "roofline_ms": ms}
            if prec in lat[k]:
                row["inference_median_ms"] = lat[k][prec]["median_ms"]
                row["fraction_of_roofline"] = ms / lat[k][prec]["median_ms"]
            rf[prec] = row
        rep["roofline"][k] = rf
    return rep


def architecture(meta: dict) -> dict:
    """The network the ONNX metadata describes (older files: MiT at output stride 16)."""
    arch = json.loads(meta.get("pourit.architecture", "null") or "null")
    return arch or {"backbone": meta.get("pourit.backbone", "mit_b0"), "output_stride": 16, "fuse_dim": 0}


def flops(arch, size: int) -> float:
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from pourit_train.model import ExportWrapper, build_from_args

    arch = {"backbone": arch, "output_stride": 16, "fuse_dim": 0} if isinstance(arch, str) else arch
    net = ExportWrapper(build_from_args(arch, 0.0).eval()).eval()
    with torch.no_grad(), FlopCounterMode(display=False) as fc:
        net(torch.zeros(1, 3, size, size))
    return fc.get_total_flops() / 1e9


def export_random(backbone: str, size: int, out: str) -> str:
    import torch

    from pourit_train.export import export_onnx
    from pourit_train.model import build_model

    torch.manual_seed(0)
    net = build_model(backbone, 0.0)
    ck = {"model": net.state_dict(), "iter": 0, "args": {"backbone": backbone, "input_size": size, "mode": "letterbox", "seed": 0}}
    ckpt = out + ".pt"
    torch.save(ck, ckpt)
    export_onnx(ckpt, out, quantize=False)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(REPO / "models/pourit-lite0.onnx"))
    ap.add_argument("--checkpoint", default=None, help="PyTorch checkpoint of the model (default: random weights)")
    ap.add_argument("--cli", default=str(REPO / "target/release/pourit-cli"))
    ap.add_argument("--no-rust", action="store_true", help="skip the Rust rows (also skipped when --cli is missing)")
    ap.add_argument("--examples", default=os.environ.get("POURIT_EXAMPLES", str(REPO.parent / "shared/data/pourit-examples")))
    ap.add_argument("--synthetic", type=int, default=6)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--b1", action="store_true", help="also time an untrained MiT-B1 at 480x480")
    ap.add_argument("--compare", default=None,
                    help="another ONNX model (e.g. the previous shipped one) timed through Rust in the same run")
    default_int8 = REPO / "models/pourit-lite0.int8.onnx"
    ap.add_argument("--int8", default=str(default_int8) if default_int8.exists() else None,
                    help="the int8 (QDQ) model for the fp32 vs int8 rows (default models/pourit-lite0.int8.onnx if present)")
    ap.add_argument("--precision-threads", default="1,2", help="thread counts of the fp32 vs int8 rows")
    ap.add_argument("--runs", type=int, default=100, help="runs per model and thread count in the fp32 vs int8 rows")
    ap.add_argument("--precision-only", action="store_true",
                    help="only the fp32 vs int8 rows, GEMM peaks and roofline (no Rust, no frame pipeline)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()

    import numpy as np
    import onnxruntime as ort

    try:
        import torch
    except ImportError:
        torch = None

    from pourit_train.frames import write_example_layout

    tmp = tempfile.mkdtemp(prefix="pourit-bench-")
    dirs = [a.examples] if os.path.isdir(a.examples) else []
    frames_real = load_frames(dirs)
    if a.synthetic:
        write_example_layout(os.path.join(tmp, "synth"), a.synthetic)
        dirs.append(os.path.join(tmp, "synth"))
    frames = load_frames(dirs)
    run_rust = not (a.no_rust or a.precision_only) and Path(a.cli).exists()

    def session(path):
        so = ort.SessionOptions()
        so.intra_op_num_threads = a.threads
        so.inter_op_num_threads = 1
        s = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
        return s, dict(s.get_modelmeta().custom_metadata_map)

    sess, meta = session(a.model)
    size = int(meta["pourit.input_size"].split("x")[0])
    mode = meta["pourit.preprocessing"]
    roi = {"half_extent": float(meta.get("pourit.roi_half_extent_m", 0.08)), "lam": float(meta.get("pourit.roi_lambda", 1.4)),
           "forward": float(meta.get("pourit.roi_forward_m", 0.06)), "drop": float(meta.get("pourit.roi_drop_m", 0.06))}
    backbone = meta.get("pourit.backbone", "mit_b0")
    arch = architecture(meta)

    report = {"model": a.model, "backbone": backbone, "input_size": size, "threads": a.threads, "frames": len(frames), "repeats": a.repeats,
              "torch": None if torch is None else torch.__version__, "onnxruntime": ort.__version__}
    if os.path.exists("/proc/loadavg"):
        report["loadavg_start"] = open("/proc/loadavg").read().split()[:3]
    if a.int8:
        report["precision"] = precision_report(a, frames_real, frames, size, mode, roi)
    if a.precision_only:
        return finish(a, report)
    if run_rust:
        report["rust"] = rust_bench(Path(a.cli), Path(a.model), dirs, a.threads, a.repeats)
    report["python_onnxruntime"] = python_bench(frames, lambda x: sess.run(["cam", "logit"], {"image": x}), size, mode, roi, a.repeats)
    if torch is not None:
        from pourit_train.model import ExportWrapper, build_from_args

        torch.set_num_threads(a.threads)
        net = build_from_args(arch, 0.0)
        if a.checkpoint:
            net.load_state_dict(torch.load(a.checkpoint, map_location="cpu", weights_only=False)["model"])
        wrap = ExportWrapper(net.eval()).eval()

        def eager(x):
            with torch.no_grad():
                cam, logit = wrap(torch.from_numpy(x))
            return cam.numpy(), logit.numpy()

        report["python_torch_eager"] = python_bench(frames, eager, size, mode, roi, a.repeats)
    g = gemm_fp32(a.threads)["gflops"]
    f = graph_gflop(a.model)["gflop"]
    f_torch = flops(arch, size) if torch is not None else None
    if a.compare and run_rust:
        cs, cmeta = session(a.compare)
        rc = rust_bench(Path(a.cli), Path(a.compare), dirs, a.threads, a.repeats)
        cf = graph_gflop(a.compare)["gflop"]
        report["compare"] = {"model": a.compare, "architecture": architecture(cmeta), "gflop": cf,
                             "rust": rc, "inference_median_ratio_model_over_compare":
                             report["rust"]["stages"]["inference"]["median_ms"] / rc["stages"]["inference"]["median_ms"]}
    roofline_ms = f / g * 1e3
    ref = report["rust"] if run_rust else report["python_onnxruntime"]
    ref_inf = ref["stages"]["inference"]["median_ms"]
    ref_total = ref["stages"]["total"]["median_ms"]
    report["roofline"] = {"gflop": f, "gflop_torch_flop_counter": f_torch, "gemm_gflops": g, "roofline_ms": roofline_ms,
                          "measured_by": "rust" if run_rust else "python_onnxruntime",
                          "rust_inference_fraction_of_roofline": roofline_ms / ref_inf,
                          "rust_non_inference_fraction_of_frame": (ref_total - ref_inf) / ref_total}
    if run_rust:
        report["ratios"] = {
            "onnxruntime_python_total_over_rust_total": report["python_onnxruntime"]["stages"]["total"]["median_ms"] / ref_total,
            "onnxruntime_python_inference_over_rust_inference": report["python_onnxruntime"]["stages"]["inference"]["median_ms"] / ref_inf,
        }
        if "python_torch_eager" in report:
            report["ratios"].update({
                "torch_eager_total_over_rust_total": report["python_torch_eager"]["stages"]["total"]["median_ms"] / ref_total,
                "torch_eager_inference_over_rust_inference": report["python_torch_eager"]["stages"]["inference"]["median_ms"] / ref_inf,
            })
    if a.b1 and run_rust and torch is not None:
        b1 = export_random("mit_b1", 480, os.path.join(tmp, "b1_480.onnx"))
        rb = rust_bench(Path(a.cli), Path(b1), [dirs[0]], a.threads, max(3, a.repeats // 4))
        s1, _ = session(b1)
        x = np.zeros((1, 3, 480, 480), np.float32)
        s1.run(None, {"image": x})
        ts = []
        for _ in range(5):
            t0 = time.perf_counter()
            s1.run(None, {"image": x})
            ts.append((time.perf_counter() - t0) * 1e3)
        f1 = graph_gflop(b1)["gflop"]
        report["mit_b1_480"] = {"gflop": f1, "rust_inference": rb["stages"]["inference"], "python_onnxruntime_inference_median_ms": float(np.median(ts)),
                                "roofline_ms": f1 / g * 1e3, "rust_fraction_of_roofline": (f1 / g * 1e3) / rb["stages"]["inference"]["median_ms"]}
    return finish(a, report)


def finish(a, report: dict) -> int:
    if os.path.exists("/proc/loadavg"):
        report["loadavg_end"] = open("/proc/loadavg").read().split()[:3]
    text = json.dumps(report, indent=1)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(text + "\n")
    print(markdown(report))
    return 0


def markdown_precision(p: dict) -> list[str]:
    rows = ["| threads | fp32 median / p90 (ms) | int8 median / p90 (ms) | int8 / fp32 (median) | speed-up |", "|---|---|---|---|---|"]
    for th, lat in p["latency"].items():
        f, i, r = lat["fp32"], lat["int8"], p["ratios"][th]
        rows.append(f"| {th} | {f['median_ms']:.2f} / {f['p90_ms']:.2f} | {i['median_ms']:.2f} / {i['p90_ms']:.2f} | "
                    f"{r['int8_over_fp32_median']:.3f} | {r['speedup_fp32_over_int8_median']:.2f}x |")
    rows += ["", "| threads | precision | GEMM peak (GFLOP/s or GOP/s, 2048^3) | via | roofline (ms) | inference median (ms) | fraction of roofline |",
             "|---|---|---|---|---|---|---|"]
    for th, rf in p["roofline"].items():
        for prec, row in rf.items():
            inf = f"{row['inference_median_ms']:.2f}" if "inference_median_ms" in row else "-"
            frac = f"{100 * row['fraction_of_roofline']:.1f}%" if "fraction_of_roofline" in row else "-"
            rows.append(f"| {th} | {prec} | {row['peak_gflops']:.0f} | {p['gemm'][th][prec]['via']} | {row['roofline_ms']:.3f} | {inf} | {frac} |")
    rows.append("")
    rows.append(f"fp32 vs int8, network only, batch 1, {p['input_count']} {p['inputs']} x {p['runs']} runs per model and thread count "
                f"(in alternating blocks of 10); model {p['gflop']:.3f} GFLOP from the ONNX graph (Conv/MatMul multiply-adds x 2); "
                f"load average after the latency runs {' '.join(p.get('loadavg_after_latency', []))}.")
    return rows


def markdown(r: dict) -> str:
    rows = []
    if "precision" in r:
        rows += markdown_precision(r["precision"]) + [""]
    if "python_onnxruntime" not in r:
        return "\n".join(rows)
    cols = [(k, t) for k, t in (("rust", "Rust"), ("python_onnxruntime", "Python + onnxruntime"),
                                 ("python_torch_eager", "Python + PyTorch eager")) if k in r]
    rows += ["| stage | " + " | ".join(f"{t} median / p99 (ms)" for _, t in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for st in ["decode", "preprocess", "inference", "postprocess", ("lift_feedback_control", "lift"), "total"]:
        rs, ps = (st, st) if isinstance(st, str) else st
        cell = lambda d, k: f"{d['stages'][k]['median_ms']:.2f} / {d['stages'][k]['p99_ms']:.2f}"
        rows.append(f"| {rs} | " + " | ".join(cell(r[k], rs if k == "rust" else ps) for k, _ in cols) + " |")
    rf = r["roofline"]
    who = "Rust" if rf["measured_by"] == "rust" else "Python onnxruntime"
    line = (f"{r['backbone']} at {r['input_size']}x{r['input_size']}, {r['threads']} threads, {r['frames']} frames x {r['repeats']} repeats. "
            + (f"Rust {r['rust']['fps_median']:.1f} frames/s end to end. " if "rust" in r else "")
            + f"Network {rf['gflop']:.2f} GFLOP; GEMM {rf['gemm_gflops']:.0f} GFLOP/s -> roofline {rf['roofline_ms']:.1f} ms; "
            f"{who} inference at {100 * rf['rust_inference_fraction_of_roofline']:.0f}% of the roofline; "
            f"non-inference {100 * rf['rust_non_inference_fraction_of_frame']:.1f}% of the frame.")
    if "ratios" in r:
        rr = r["ratios"]
        line += (" Ratios (Python / Rust, whole frame): "
                 + (f"PyTorch eager {rr['torch_eager_total_over_rust_total']:.2f}x, " if "torch_eager_total_over_rust_total" in rr else "")
                 + f"onnxruntime {rr['onnxruntime_python_total_over_rust_total']:.2f}x.")
    rows += ["", line]
    if "mit_b1_480" in r:
        b = r["mit_b1_480"]
        rows.append(f"MiT-B1 at 480x480 (untrained fp32): {b['gflop']:.1f} GFLOP, Rust inference median {b['rust_inference']['median_ms']:.0f} ms "
                    f"(p99 {b['rust_inference']['p99_ms']:.0f}), onnxruntime-Python {b['python_onnxruntime_inference_median_ms']:.0f} ms, "
                    f"roofline {b['roofline_ms']:.0f} ms -> {100 * b['rust_fraction_of_roofline']:.0f}% of the roofline.")
    if "compare" in r:
        c = r["compare"]
        ci, mi = c["rust"]["stages"]["inference"], r["rust"]["stages"]["inference"]
        rows.append(f"Same run, Rust inference: this model median {mi['median_ms']:.2f} ms (p99 {mi['p99_ms']:.2f}, "
                    f"{r['roofline']['gflop']:.2f} GFLOP) vs {os.path.basename(c['model'])} median {ci['median_ms']:.2f} ms "
                    f"(p99 {ci['p99_ms']:.2f}, {c['gflop']:.2f} GFLOP): ratio {c['inference_median_ratio_model_over_compare']:.2f}; "
                    f"whole frame {r['rust']['stages']['total']['median_ms']:.2f} vs {c['rust']['stages']['total']['median_ms']:.2f} ms.")
    return "\n".join(rows)


if __name__ == "__main__":
    raise SystemExit(main())
