"""``pourit-export``: write the ONNX model the runtime loads, with validated metadata, and check
PyTorch vs onnxruntime parity.

Graph: input ``image`` float32 (B, 3, S, S), normalised RGB (see preprocess.py), dynamic batch;
outputs ``cam`` float32 (B, 1, S/16, S/16) = conv2d(F4, classifier.weight) (raw: before ReLU,
upsampling and min-max) and ``logit`` float32 (B, 1) (the classifier's logit; positive <=> liquid).
Metadata (``metadata_props``, all strings): see :func:`build_metadata`.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

FORMAT_VERSION = "1"


def strip_provenance(model) -> int:
    """Removes what the exporter records about the exporting machine: the per-node
    ``metadata_props`` the dynamo exporter writes (``pkg.torch.onnx.stack_trace`` with the source
    files' absolute paths, ``class_hierarchy``, ``fx_node``, ``name_scopes``, ``namespace``, the
    rewriter's rule names). They are debugging aids of one export, not part of the model: the
    graph, its weights and the model's own ``metadata_props`` stay. -> the number removed."""
    n = 0
    for node in model.graph.node:
        n += len(node.metadata_props)
        del node.metadata_props[:]
    return n


def build_metadata(args_ckpt: dict, iter_done: int, eval_report: dict | None = None, extra: dict | None = None,
                   default_sigma: float = 0.7) -> dict:
    from .preprocess import MEAN, STD, roi_from_args

    roi = roi_from_args(args_ckpt)
    size = int(args_ckpt["input_size"])
    cam_stride = 8 if int(args_ckpt.get("fuse_dim", 0)) else int(args_ckpt.get("output_stride", 16))
    md = {
        "pourit.format_version": FORMAT_VERSION,
        "pourit.backbone": args_ckpt["backbone"],
        "pourit.input_size": f"{size}x{size}",
        "pourit.input_layout": "NCHW float32 RGB, (x - mean) / std on 0..255 values",
        "pourit.mean": json.dumps([float(v) for v in MEAN]),
        "pourit.std": json.dumps([float(v) for v in STD]),
        "pourit.output_stride": str(cam_stride),
        "pourit.outputs": f"cam: raw CAM (B,1,S/{cam_stride},S/{cam_stride}) before upsample/ReLU/min-max; logit: (B,1), >0 = liquid",
        "pourit.preprocessing": args_ckpt["mode"],
        "pourit.roi_lambda": repr(roi["lam"]),
        "pourit.roi_half_extent_m": repr(roi["half_extent"]),
        "pourit.roi_forward_m": repr(roi["forward"]),
        "pourit.roi_drop_m": repr(roi["drop"]),
        "pourit.roi_spec": "python/train/pourit_train/preprocess.py roi_box (DeepIM crop around t + forward*a - drop*g)",
        "pourit.resample": "bilinear, zero outside, pixel-centre aligned (roi_align aligned=True); no antialias",
        "pourit.cam_postprocess": "bilinear upsample to SxS (align_corners=False), ReLU, (c-min)/(max+1e-5), x (logit>0)",
        "pourit.default_sigma": str(default_sigma),
        "pourit.object_frame": "Tobj2cam: +y neck axis, z = lifting-plane normal axis (before removing gravity)",
        "pourit.training_data": str(args_ckpt.get("data", "")),
        "pourit.training_domain": f"{args_ckpt.get('domain', 'seen')}/{args_ckpt.get('split', 'train')}",
        "pourit.training_seed": str(args_ckpt.get("seed", "")),
        "pourit.training_iters": str(iter_done),
        "pourit.training_loss": ("cls-only" if args_ckpt.get("cls_only") else
                                 "cls" + ("" if args_ckpt.get("no_pos") else "+pos") + ("" if args_ckpt.get("no_neg") else "+neg")
                                 + f" (contrast from iteration {args_ckpt.get('contrast_start')}, weight {args_ckpt.get('contrast_weight', 1.0)})"
                                 + (f" + pixel-level auxiliary (Dice+BCE) weight {args_ckpt['pixel_weight']} from iteration {args_ckpt.get('pixel_start', 0)}"
                                    if float(args_ckpt.get("pixel_weight", 0) or 0) > 0 else "")),
        "pourit.pretrained": str(args_ckpt.get("pretrained") or "none"),
        "pourit.architecture": json.dumps({"backbone": args_ckpt["backbone"],
                                           "output_stride": int(args_ckpt.get("output_stride", 16)),
                                           "fuse_dim": int(args_ckpt.get("fuse_dim", 0))}, sort_keys=True),
        "pourit.cam_features": (f"stride-8 fusion of the head (stride {int(args_ckpt.get('output_stride', 16))}) and stage-3 features"
                                if int(args_ckpt.get("fuse_dim", 0))
                                else "last backbone features"),
    }
    if eval_report is not None:
        md["pourit.eval"] = json.dumps(eval_summary(eval_report), sort_keys=True)
    if extra:
        md.update({k: str(v) for k, v in extra.items()})
    return md


def eval_summary(eval_report: dict) -> dict:
    """The ``pourit.eval`` metadata of a ``pourit-eval`` report: per split mIoU and F1, and the
    real frames' mean IoU against the reference masks."""
    ev = {}
    for k, v in eval_report.get("splits", {}).items():
        ev[k] = {"miou_mean_0.5_0.7": round(v["model"]["miou_mean_0.5_0.7"], 4),
                 "miou_0.5": round(v["model"]["sigma_0.5"]["miou"], 4),
                 "miou_0.7": round(v["model"]["sigma_0.7"]["miou"], 4),
                 "miou_0.9": round(v["model"]["sigma_0.9"]["miou"], 4),
                 "cls_f1": round(v["classifier"]["f1"], 4)}
    if "real_frames_mean_iou" in eval_report:
        ev["real_frames_iou_vs_reference"] = round(eval_report["real_frames_mean_iou"], 4)
    return ev


QUANT_MIN_NUMEL = 1024


def quantize_state_dict(sd: dict, min_numel: int = QUANT_MIN_NUMEL) -> dict:
    """Weight-only int8 rounding (symmetric, per output channel = axis 0 of the torch tensor) of
    every tensor with >= 2 dims and >= ``min_numel`` elements: w -> round(w / s) * s, s = max|w| / 127.
    The exported file stores these tensors as int8 + per-channel scale (Cast, Mul), so the
    ONNX graph computes in float32 with exactly these weights (parity with torch stays ~1e-6)."""
    import torch

    out = {}
    for k, w in sd.items():
        if torch.is_floating_point(w) and w.ndim >= 2 and w.numel() >= min_numel:
            dims = tuple(range(1, w.ndim))
            s = (w.abs().amax(dim=dims, keepdim=True) / 127.0).clamp_min(1e-12)
            out[k] = (torch.round(w / s).clamp(-127, 127) * s).to(w.dtype)
        else:
            out[k] = w
    return out


def pack_int8_initializers(model, min_numel: int = QUANT_MIN_NUMEL) -> int:
    """Replace float initializers whose values are exactly int8 * per-axis scale (see
    :func:`quantize_state_dict`; the exporter may have transposed them) by int8 -> Cast -> Mul(scale)."""
    import onnx
    from onnx import helper, numpy_helper

    g = model.graph
    new_nodes, keep, packed = [], [], 0
    for init in g.initializer:
        w = numpy_helper.to_array(init)
        if init.data_type != onnx.TensorProto.FLOAT or w.ndim < 2 or w.size < min_numel:
            keep.append(init)
            continue
        done = False
        for axis in range(w.ndim):
            other = tuple(i for i in range(w.ndim) if i != axis)
            s = (np.abs(w).max(axis=other) / 127.0).astype(np.float32)
            s = np.maximum(s, np.float32(1e-12))
            shp = [1] * w.ndim
            shp[axis] = -1
            q = np.round(w / s.reshape(shp))
            if np.abs(q).max() > 127:
                continue
            err = np.abs(q.astype(np.float32) * s.reshape(shp) - w).max()
            if err <= 1e-6 * max(float(np.abs(w).max()), 1e-12):
                # Cast + Mul rather than DequantizeLinear: onnxruntime's QDQ fusions would otherwise
                # turn DQ -> MatMul into integer kernels with dynamically quantised activations.
                qn, sn, fn = init.name + "_int8", init.name + "_scale", init.name + "_int8_f"
                keep.append(numpy_helper.from_array(q.astype(np.int8), qn))
                keep.append(numpy_helper.from_array(s.reshape([w.shape[i] if i == axis else 1 for i in range(w.ndim)]), sn))
                new_nodes.append(helper.make_node("Cast", [qn], [fn], to=onnx.TensorProto.FLOAT, name=init.name + "_cast"))
                new_nodes.append(helper.make_node("Mul", [fn, sn], [init.name], name=init.name + "_scale_mul"))
                packed += 1
                done = True
                break
        if not done:
            keep.append(init)
    del g.initializer[:]
    g.initializer.extend(keep)
    old = list(g.node)
    del g.node[:]
    g.node.extend(new_nodes + old)
    return packed


def load_net(ckpt_path: str, quantize: bool):
    import torch

    from .model import build_from_args

    ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    net = build_from_args(ck["args"], 0.0)
    sd = ck["model"]
    net.load_state_dict(quantize_state_dict(sd) if quantize else sd)
    net.eval()
    return net, ck


def export_onnx(ckpt_path: str, out_path: str, eval_json: str | None = None, opset: int = 18, dynamic_batch: bool = True,
                dynamo: bool = True, quantize: bool = True, default_sigma: float = 0.7) -> dict:
    import onnx
    import torch

    from .model import ExportWrapper

    net, ck = load_net(ckpt_path, quantize)
    a = ck["args"]
    net.eval()
    wrap = ExportWrapper(net).eval()
    S = int(a["input_size"])
    x = torch.zeros(2 if dynamic_batch else 1, 3, S, S)
    tmp = out_path + ".tmp.onnx"
    kw = dict(input_names=["image"], output_names=["cam", "logit"], opset_version=opset)
    if dynamo:
        ds = {"image": {0: torch.export.Dim("batch", min=1, max=64)}} if dynamic_batch else None
        torch.onnx.export(wrap, (x,), tmp, dynamo=True, dynamic_shapes=ds, external_data=False, **kw)
    else:
        dyn = {"image": {0: "batch"}, "cam": {0: "batch"}, "logit": {0: "batch"}} if dynamic_batch else None
        torch.onnx.export(wrap, (x,), tmp, dynamo=False, dynamic_axes=dyn, **kw)
    m = onnx.load(tmp)
    rep = json.load(open(eval_json)) if eval_json else None
    extra = {"pourit.weights": "int8 per-channel weight-only (Cast+Mul by scale), float32 compute" if quantize else "float32"}
    if quantize:
        n = pack_int8_initializers(m)
        extra["pourit.weights_packed"] = n
    strip_provenance(m)
    md = build_metadata(a, int(ck.get("iter", 0)), rep, extra, default_sigma)
    del m.metadata_props[:]
    for k, v in md.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    m.doc_string = "PourIt! liquid CAM classifier (pourit_train)"
    onnx.checker.check_model(m)
    onnx.save(m, out_path)
    for f in (tmp, tmp + ".data"):
        if os.path.exists(f):
            os.remove(f)
    return md


def parity(ckpt_path: str, onnx_path: str, inputs: np.ndarray, quantize: bool = True) -> float:
    """Max abs difference between torch (same weights as exported) and onnxruntime, both outputs."""
    import onnxruntime as ort
    import torch

    from .model import ExportWrapper

    net, _ = load_net(ckpt_path, quantize)
    wrap = ExportWrapper(net).eval()
    with torch.no_grad():
        cam_t, logit_t = wrap(torch.from_numpy(inputs))
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(onnx_path, so, providers=["CPUExecutionProvider"])
    cam_o, logit_o = sess.run(["cam", "logit"], {"image": inputs})
    return float(max(np.abs(cam_t.numpy() - cam_o).max(), np.abs(logit_t.numpy() - logit_o).max()))


def parity_inputs(ckpt_args: dict, real_dir: str | None, synth_root: str | None, n_synth: int = 3) -> np.ndarray:
    """Preprocessed real and synthetic frames (as the runtime would feed them)."""
    import glob

    from PIL import Image

    from .data import PourItSplit
    from .preprocess import preprocess, roi_from_args

    S = int(ckpt_args["input_size"])
    xs = []
    if real_dir:
        for p in sorted(glob.glob(os.path.join(real_dir, "*_rgb.png"))):
            stem = p[: -len("_rgb.png")]
            rgb = np.asarray(Image.open(p).convert("RGB"))
            K = np.loadtxt(stem + "_camK.txt") if os.path.exists(stem + "_camK.txt") else None
            T = np.loadtxt(stem + "_Tobj2cam.txt") if os.path.exists(stem + "_Tobj2cam.txt") else None
            Tc = np.loadtxt(stem + "_Tcam2base.txt") if os.path.exists(stem + "_Tcam2base.txt") else None
            mode = ckpt_args["mode"] if (T is not None and Tc is not None) else "letterbox"
            xs.append(preprocess(rgb, mode, S, K, T, Tc, roi_from_args(ckpt_args))[0])
    if synth_root:
        for dom in ("seen", "unseen"):
            d = os.path.join(synth_root, dom)
            names = [sp for sp in ("test", "val") if os.path.exists(os.path.join(d, f"{sp}.txt"))
                     and open(os.path.join(d, f"{sp}.txt")).read().strip()]
            if not names:
                continue
            sp = PourItSplit(d, names[0])
            for i in range(min(n_synth, len(sp))):
                s = sp.load(i)
                xs.append(preprocess(s["rgb"], ckpt_args["mode"], S, s.get("K"), s.get("camera_from_source"), s.get("base_from_camera"),
                                     roi_from_args(ckpt_args))[0])
    if not xs:
        xs.append(np.random.default_rng(0).normal(0, 1, (3, S, S)).astype(np.float32))
    return np.stack(xs).astype(np.float32)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="pourit-export", description="Export a checkpoint to ONNX with metadata.")
    ap.add_argument("checkpoint")
    ap.add_argument("--out", required=True)
    ap.add_argument("--eval-json", default=None, help="pourit-eval report whose numbers go into the metadata")
    ap.add_argument("--opset", type=int, default=18)
    ap.add_argument("--static-batch", action="store_true")
    ap.add_argument("--legacy-exporter", action="store_true", help="torch.onnx dynamo=False")
    ap.add_argument("--real", default=None, help="real frames for the parity check")
    ap.add_argument("--data", default=None, help="synthetic dataset root for the parity check")
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--float32-weights", action="store_true", help="do not pack weights as int8 (4x larger file)")
    ap.add_argument("--default-sigma", type=float, default=0.7, help="mask threshold the runtime uses by default")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    q = not a.float32_weights
    md = export_onnx(a.checkpoint, a.out, a.eval_json, a.opset, not a.static_batch, not a.legacy_exporter, q,
                     a.default_sigma)
    ck = torch.load(a.checkpoint, map_location="cpu", weights_only=False)
    x = parity_inputs(ck["args"], a.real, a.data)
    d = parity(a.checkpoint, a.out, x, q)
    print(json.dumps({"out": a.out, "bytes": os.path.getsize(a.out), "parity_max_abs": d, "parity_frames": len(x),
                      "metadata": md}, indent=1))
    if d > a.tol:
        print(f"PARITY FAILED: {d} > {a.tol}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
