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
* optionally MiT-B1 at 480x480 (untrained fp32 export) through Rust and onnxruntime.

Usage: .venv/bin/python scripts/bench_inference.py [--model models/pourit-lite0.onnx] [--threads 2]
       [--synthetic 6] [--repeats 20] [--b1] [--json out/bench_inference.json]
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
    ap.add_argument("--examples", default=os.environ.get("POURIT_EXAMPLES", str(REPO.parent / "shared/data/pourit-examples")))
    ap.add_argument("--synthetic", type=int, default=6)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--b1", action="store_true", help="also time an untrained MiT-B1 at 480x480")
    ap.add_argument("--compare", default=None,
                    help="another ONNX model (e.g. the previous shipped one) timed through Rust in the same run")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()

    import numpy as np
    import onnxruntime as ort
    import torch

    from pourit_train.frames import write_example_layout
    from pourit_train.model import ExportWrapper, build_from_args

    tmp = tempfile.mkdtemp(prefix="pourit-bench-")
    dirs = [a.examples] if os.path.isdir(a.examples) else []
    if a.synthetic:
        write_example_layout(os.path.join(tmp, "synth"), a.synthetic)
        dirs.append(os.path.join(tmp, "synth"))
    frames = load_frames(dirs)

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

    report = {"model": a.model, "backbone": backbone, "input_size": size, "threads": a.threads, "frames": len(frames), "repeats": a.repeats}
    report["rust"] = rust_bench(Path(a.cli), Path(a.model), dirs, a.threads, a.repeats)
    report["python_onnxruntime"] = python_bench(frames, lambda x: sess.run(["cam", "logit"], {"image": x}), size, mode, roi, a.repeats)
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
    g = gemm_rate(a.threads)
    f = flops(arch, size)
    if a.compare:
        cs, cmeta = session(a.compare)
        rc = rust_bench(Path(a.cli), Path(a.compare), dirs, a.threads, a.repeats)
        cf = flops(architecture(cmeta), int(cmeta["pourit.input_size"].split("x")[0]))
        report["compare"] = {"model": a.compare, "architecture": architecture(cmeta), "gflop": cf,
                             "rust": rc, "inference_median_ratio_model_over_compare":
                             report["rust"]["stages"]["inference"]["median_ms"] / rc["stages"]["inference"]["median_ms"]}
    roofline_ms = f / g * 1e3
    rust_inf = report["rust"]["stages"]["inference"]["median_ms"]
    rust_total = report["rust"]["stages"]["total"]["median_ms"]
    report["roofline"] = {"gflop": f, "gemm_gflops": g, "roofline_ms": roofline_ms,
                          "rust_inference_fraction_of_roofline": roofline_ms / rust_inf,
                          "rust_non_inference_fraction_of_frame": (rust_total - rust_inf) / rust_total}
    report["ratios"] = {
        "torch_eager_total_over_rust_total": report["python_torch_eager"]["stages"]["total"]["median_ms"] / rust_total,
        "onnxruntime_python_total_over_rust_total": report["python_onnxruntime"]["stages"]["total"]["median_ms"] / rust_total,
        "torch_eager_inference_over_rust_inference": report["python_torch_eager"]["stages"]["inference"]["median_ms"] / rust_inf,
        "onnxruntime_python_inference_over_rust_inference": report["python_onnxruntime"]["stages"]["inference"]["median_ms"] / rust_inf,
    }
    if a.b1:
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
        f1 = flops("mit_b1", 480)
        report["mit_b1_480"] = {"gflop": f1, "rust_inference": rb["stages"]["inference"], "python_onnxruntime_inference_median_ms": float(np.median(ts)),
                                "roofline_ms": f1 / g * 1e3, "rust_fraction_of_roofline": (f1 / g * 1e3) / rb["stages"]["inference"]["median_ms"]}
    text = json.dumps(report, indent=1)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(text + "\n")
    print(markdown(report))
    return 0


def markdown(r: dict) -> str:
    rows = ["| stage | Rust median / p99 (ms) | Python + onnxruntime median / p99 | Python + PyTorch eager median / p99 |", "|---|---|---|---|"]
    for st in ["decode", "preprocess", "inference", "postprocess", ("lift_feedback_control", "lift"), "total"]:
        rs, ps = (st, st) if isinstance(st, str) else st
        cell = lambda d, k: f"{d['stages'][k]['median_ms']:.2f} / {d['stages'][k]['p99_ms']:.2f}"
        rows.append(f"| {rs} | {cell(r['rust'], rs)} | {cell(r['python_onnxruntime'], ps)} | {cell(r['python_torch_eager'], ps)} |")
    rf = r["roofline"]
    rows.append("")
    rows.append(f"{r['backbone']} at {r['input_size']}x{r['input_size']}, {r['threads']} threads, {r['frames']} frames x {r['repeats']} repeats. "
                f"Rust {r['rust']['fps_median']:.1f} frames/s end to end. "
                f"Network {rf['gflop']:.2f} GFLOP; GEMM {rf['gemm_gflops']:.0f} GFLOP/s -> roofline {rf['roofline_ms']:.1f} ms; "
                f"Rust inference at {100 * rf['rust_inference_fraction_of_roofline']:.0f}% of the roofline; "
                f"non-inference {100 * rf['rust_non_inference_fraction_of_frame']:.1f}% of the frame. "
                f"Ratios (Python / Rust, whole frame): PyTorch eager {r['ratios']['torch_eager_total_over_rust_total']:.2f}x, "
                f"onnxruntime {r['ratios']['onnxruntime_python_total_over_rust_total']:.2f}x.")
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
