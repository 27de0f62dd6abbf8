"""``pourit-eval``: evaluate a checkpoint (.pt, needs torch) or an exported ONNX file (.onnx, needs
only numpy, onnxruntime and pillow) on synthetic/real splits, with two baselines computed by the
same code, a JSON report and a picture grid.

Metrics per split: mIoU (two classes, from a confusion matrix accumulated over the split, in the
source image's pixels) at sigma 0.5, 0.7, 0.9 and the paper's headline mean of 0.5 and 0.7;
pixel accuracy and mean accuracy; classifier precision / recall / F1 (logit > 0).
Baselines: "all_background" (empty masks) and "threshold" (colour difference to the local mean,
restricted to the same crop box the model sees, threshold tuned on the domain's val split).
Real frames: IoU of the model's mask (sigma 0.7) against the reference model's mask.
Diagnostics: the same mIoU for the CAM without the class gate, on all frames and on positives.
Picture grid rows: image | CAM heat map (before the gate) | mask (sigma 0.7, gated) | ground truth.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import time

import numpy as np
from PIL import Image

from .camproc import Confusion, cls_metrics, iou, normalize_cam, par_refine, threshold_baseline_score
from .data import PourItSplit
from .preprocess import MEAN, STD, crop_resize, letterbox_box, normalize_image, paste_back, roi_box, roi_from_args

SIGMAS = (0.5, 0.7, 0.9)


class OnnxPredictor:
    def __init__(self, path: str, threads: int = 1):
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        self.sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
        self.meta = dict(self.sess.get_modelmeta().custom_metadata_map)
        self.size = int(self.meta.get("pourit.input_size", "256").split("x")[0])
        self.mode = self.meta.get("pourit.preprocessing", "letterbox")
        self.roi = {"half_extent": float(self.meta.get("pourit.roi_half_extent_m", "0.08")),
                    "lam": float(self.meta.get("pourit.roi_lambda", "1.4")),
                    "forward": float(self.meta.get("pourit.roi_forward_m", "0.06")),
                    "drop": float(self.meta.get("pourit.roi_drop_m", "0.06"))}
        mean = json.loads(self.meta.get("pourit.mean", "null")) or MEAN.tolist()
        std = json.loads(self.meta.get("pourit.std", "null")) or STD.tolist()
        if not (np.allclose(mean, MEAN) and np.allclose(std, STD)):
            raise ValueError("unexpected mean/std in the model metadata")

    def __call__(self, x: np.ndarray):
        cam, logit = self.sess.run(["cam", "logit"], {"image": x.astype(np.float32)})
        return cam, logit


class TorchPredictor:
    def __init__(self, path: str, threads: int = 1):
        import torch

        from .model import build_from_args

        torch.set_num_threads(threads)
        ck = torch.load(path, map_location="cpu", weights_only=False)
        a = ck["args"]
        self.net = build_from_args(a, 0.0)
        self.net.load_state_dict(ck["model"])
        self.net.eval()
        self.size = int(a["input_size"])
        self.mode = a["mode"]
        self.roi = roi_from_args(a)
        self.meta = {"checkpoint": path, "iter": ck.get("iter"), "args": a}
        self._torch = torch

    def __call__(self, x: np.ndarray):
        torch = self._torch
        with torch.no_grad():
            logit, f4 = self.net(torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)))
            cam = self.net.cam(f4)
        return cam.numpy(), logit.numpy()


def load_predictor(path: str, threads: int = 1):
    return OnnxPredictor(path, threads) if path.endswith(".onnx") else TorchPredictor(path, threads)


def box_for(pred, sample):
    H, W = sample["rgb"].shape[:2]
    box = None
    if pred.mode == "roi" and "camera_from_source" in sample and "base_from_camera" in sample:
        box = roi_box(sample["K"], sample["camera_from_source"], sample["base_from_camera"], pred.size, pred.size, **pred.roi)
    return box if box is not None else letterbox_box(W, H)


def infer(pred, samples, flip: bool = False, batch: int = 8, par: bool = False):
    """-> list of (cam in source image coords (H,W) float32 in [0,1], logit, box, cam without the
    class gate). ``par``: pixel-adaptive refinement of the normalised CAM on the crop before it is
    pasted back (evaluation option)."""
    out = []
    for b0 in range(0, len(samples), batch):
        chunk = samples[b0:b0 + batch]
        boxes = [box_for(pred, s) for s in chunk]
        xs = np.stack([normalize_image(crop_resize(s["rgb"], bx, pred.size, pred.size)) for s, bx in zip(chunk, boxes)])
        cam, logit = pred(xs)
        if flip:
            cam_f, logit_f = pred(np.ascontiguousarray(xs[..., ::-1]))
            cam = np.maximum(cam, cam_f[..., ::-1])
        for s, bx, c, lg, x in zip(chunk, boxes, cam, logit, xs):
            H, W = s["rgb"].shape[:2]
            cn = normalize_cam(c[0], pred.size, pred.size, None)
            if par:
                cn = par_refine(cn, x)
                cn = cn / (cn.max() + 1e-5)
            cu = paste_back(cn, bx, W, H)
            out.append((cu if float(lg[0]) > 0 else np.zeros_like(cu), float(lg[0]), bx, cu))
    return out


def box_mask(box, W, H):
    x0, y0, w, h = box
    m = np.zeros((H, W), bool)
    u0, u1 = max(0, int(np.floor(x0))), min(W, int(np.ceil(x0 + w)))
    v0, v1 = max(0, int(np.floor(y0))), min(H, int(np.ceil(y0 + h)))
    m[v0:v1, u0:u1] = True
    return m


THRESHOLDS = np.round(np.arange(0.1, 1.51, 0.05), 3)


def tune_threshold(samples, boxes) -> float:
    confs = [Confusion() for _ in THRESHOLDS]
    for s, bx in zip(samples, boxes):
        H, W = s["rgb"].shape[:2]
        sc = threshold_baseline_score(s["rgb"]) * box_mask(bx, W, H)
        for c, t in zip(confs, THRESHOLDS):
            c.add(s["mask"], sc > t)
    best = int(np.argmax([c.metrics()["miou"] for c in confs]))
    return float(THRESHOLDS[best])


def heat(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0, 1)
    r = np.clip(1.5 - np.abs(4 * c - 3), 0, 1)
    g = np.clip(1.5 - np.abs(4 * c - 2), 0, 1)
    b = np.clip(1.5 - np.abs(4 * c - 1), 0, 1)
    return (np.stack([r, g, b], -1) * 255).astype(np.uint8)


def grid_rows(samples, results, sigma=0.7, tile=160, n=8):
    rows = []
    for s, (cam, logit, bx, *_rest) in list(zip(samples, results))[:n]:
        img = s["rgb"]
        hm = (0.5 * img + 0.5 * heat(_rest[0] if _rest else cam)).astype(np.uint8)  # CAM before the class gate
        m = np.repeat(((cam > sigma) * 255).astype(np.uint8)[..., None], 3, -1)
        gt = np.repeat((s.get("mask", np.zeros(img.shape[:2])) * 255).astype(np.uint8)[..., None], 3, -1)
        tiles = [Image.fromarray(a).resize((tile, tile), Image.BILINEAR) for a in (img, hm, m, gt)]
        row = Image.new("RGB", (tile * 4, tile))
        for k, t in enumerate(tiles):
            row.paste(t, (k * tile, 0))
        rows.append(row)
    return rows


def evaluate_split(pred, root: str, split: str, flip=False, limit=0, val_root_split=None, progress=True, par=False):
    sp = PourItSplit(root, split)
    n = len(sp) if not limit else min(limit, len(sp))
    samples = [sp.load(i) for i in range(n)]
    if any("mask" not in s for s in samples):
        raise ValueError(f"{root}/{split} has no Annotations")
    t0 = time.time()
    res = infer(pred, samples, flip=flip, par=par)
    dt = time.time() - t0
    confs = {s: Confusion() for s in SIGMAS}
    ung = {s: Confusion() for s in SIGMAS}
    sweep = {round(float(x), 2): Confusion() for x in np.arange(0.1, 0.95, 0.1)}
    pos_only = {s: Confusion() for s in SIGMAS}
    for s, (cam, logit, bx, cu) in zip(samples, res):
        for sg in SIGMAS:
            confs[sg].add(s["mask"], cam > sg)
            ung[sg].add(s["mask"], cu > sg)
            if s["mask"].any():
                pos_only[sg].add(s["mask"], cu > sg)
        for sg, c in sweep.items():
            c.add(s["mask"], cam > sg)
    model = {f"sigma_{sg}": confs[sg].metrics() for sg in SIGMAS}
    model["miou_mean_0.5_0.7"] = 0.5 * (model["sigma_0.5"]["miou"] + model["sigma_0.7"]["miou"])
    # diagnostics: the CAM without the class gate, on all frames and on the positive frames only
    diag = {"ungated": {f"sigma_{sg}": ung[sg].metrics() for sg in SIGMAS},
            "ungated_positive_frames": {f"sigma_{sg}": pos_only[sg].metrics() for sg in SIGMAS}}
    for d in diag.values():
        d["miou_mean_0.5_0.7"] = 0.5 * (d["sigma_0.5"]["miou"] + d["sigma_0.7"]["miou"])
    diag["sigma_sweep_miou"] = {str(k): c.metrics()["miou"] for k, c in sweep.items()}
    labels = [s["label"] if s["label"] is not None else float(s["mask"].any()) for s in samples]
    cls = cls_metrics(np.array(labels) > 0.5, [r[1] > 0 for r in res])
    # baselines
    bg = Confusion()
    for s in samples:
        bg.add(s["mask"], np.zeros_like(s["mask"]))
    if val_root_split is not None:
        vsp = PourItSplit(*val_root_split)
        vn = len(vsp) if not limit else min(limit, len(vsp))
        vs = [vsp.load(i) for i in range(vn)]
        thr = tune_threshold(vs, [box_for(pred, s) for s in vs])
    else:
        thr = tune_threshold(samples, [r[2] for r in res])
    th = Confusion()
    for s, r in zip(samples, res):
        H, W = s["rgb"].shape[:2]
        th.add(s["mask"], (threshold_baseline_score(s["rgb"]) * box_mask(r[2], W, H)) > thr)
    return {
        "frames": n, "positives": int(np.sum(np.array(labels) > 0.5)), "model": model, "classifier": cls,
        "cam_diagnostics": diag,
        "baselines": {"all_background": bg.metrics(), "threshold": {**th.metrics(), "threshold": thr}},
        "seconds_per_frame": dt / max(1, n) / (2 if flip else 1),
    }, samples, res


def lowest_point_base(mask: np.ndarray, K, camera_from_source, base_from_camera):
    """The liquid point with the lowest base-frame z, lifted onto the source container's plane
    (the reference's published point), or None for an empty mask."""
    from .postprocess import lift, lowest_lifted_point, mask_pixels_uv

    uv = mask_pixels_uv(mask)
    if len(uv) == 0:
        return None
    P_cam, P_base = lift(uv, K, camera_from_source, base_from_camera)
    low, _ = lowest_lifted_point(P_cam, P_base, uv)
    return None if low is None else np.asarray(low)


def evaluate_real(pred, real_dir: str, sigma=0.7, full_masks_dir: str | None = None, flip: bool = False,
                  par: bool = False):
    """Real frames: IoU against the reference model's mask and, with ``full_masks_dir``, against
    the hand-labelled full-stream masks (``<frame>_fullmask.png``), and the distance (mm) between
    the lowest liquid point lifted from the model's mask and from the full-stream mask."""
    out = {}
    for rgbp in sorted(glob.glob(os.path.join(real_dir, "*_rgb.png"))):
        stem = rgbp[: -len("_rgb.png")]
        if not os.path.exists(stem + "_mask.png"):
            continue
        s = {"rgb": np.asarray(Image.open(rgbp).convert("RGB"))}
        if os.path.exists(stem + "_Tobj2cam.txt"):
            s["K"] = np.loadtxt(stem + "_camK.txt")
            s["camera_from_source"] = np.loadtxt(stem + "_Tobj2cam.txt")
            s["base_from_camera"] = np.loadtxt(stem + "_Tcam2base.txt")
        ref = np.asarray(Image.open(stem + "_mask.png").convert("L")) > 127
        cam, logit, bx, cu = infer(pred, [s], flip=flip, par=par)[0]
        name = os.path.basename(stem)
        m = cam > sigma
        r = {"iou_vs_reference": iou(m, ref), "logit": logit, "iou_vs_reference_ungated": iou(cu > sigma, ref),
             "mask_pixels": int(m.sum()), "reference_pixels": int(ref.sum()), "box": [float(b) for b in bx]}
        full_p = os.path.join(full_masks_dir, name + "_fullmask.png") if full_masks_dir else None
        if full_p and os.path.exists(full_p):
            full = np.asarray(Image.open(full_p).convert("L")) > 127
            r["iou_vs_full"] = iou(m, full)
            r["iou_vs_full_ungated"] = iou(cu > sigma, full)
            r["iou_vs_full_sigma_0.5"] = iou(cam > 0.5, full)
            r["full_pixels"] = int(full.sum())
            if "K" in s:
                lo_full = lowest_point_base(full, s["K"], s["camera_from_source"], s["base_from_camera"])
                lo_model = lowest_point_base(m, s["K"], s["camera_from_source"], s["base_from_camera"])
                lo_ref = lowest_point_base(ref, s["K"], s["camera_from_source"], s["base_from_camera"])
                r["lowest_full_base"] = None if lo_full is None else lo_full.tolist()
                r["lowest_model_base"] = None if lo_model is None else lo_model.tolist()
                if lo_full is not None and lo_model is not None:
                    r["lowest_error_mm"] = float(1000 * np.linalg.norm(lo_model - lo_full))
                if lo_full is not None and lo_ref is not None:
                    r["reference_mask_lowest_error_mm"] = float(1000 * np.linalg.norm(lo_ref - lo_full))
        out[name] = r
        s["mask"] = ref.astype(np.uint8)
        out[name]["_sample"] = (s, (cam, logit, bx, cu))
    return out


def summarise(report: dict) -> dict:
    """The headline numbers of a report: per split mIoU (mean, 0.5, 0.7), classifier F1, and per
    real frame the IoUs and the lowest-point error."""
    out = {"model": report.get("model"), "flip_tta": report.get("flip_tta"), "par": report.get("par"), "splits": {}}
    for k, v in report.get("splits", {}).items():
        m = v["model"]
        out["splits"][k] = {"frames": v["frames"], "miou_mean_0.5_0.7": round(m["miou_mean_0.5_0.7"], 4),
                            "miou_0.5": round(m["sigma_0.5"]["miou"], 4), "miou_0.7": round(m["sigma_0.7"]["miou"], 4),
                            "cls_f1": round(v["classifier"]["f1"], 4)}
    out["real_frames"] = {k: {kk: v[kk] for kk in ("iou_vs_full", "iou_vs_reference", "lowest_error_mm") if kk in v}
                          for k, v in report.get("real_frames", {}).items()}
    return out


def combine(argv) -> int:
    """``pourit-eval combine MAIN.json NAME=REPORT.json ... --out OUT.json``: MAIN's report with the
    summaries of the others under ``comparisons`` (the shipped model's report with every row)."""
    ap = argparse.ArgumentParser(prog="pourit-eval combine")
    ap.add_argument("main")
    ap.add_argument("others", nargs="*", help="NAME=REPORT.json")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    rep = json.load(open(a.main))
    rep["comparisons"] = {}
    for o in a.others:
        name, _, path = o.partition("=")
        if not path:
            raise SystemExit(f"pourit-eval combine: expected NAME=REPORT.json, got {o!r}")
        rep["comparisons"][name] = summarise(json.load(open(path)))
    with open(a.out, "w") as f:
        f.write(json.dumps(rep, indent=1, sort_keys=True, default=float) + "\n")
    return 0


def main(argv=None):
    import sys

    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "combine":
        return combine(argv[1:])
    ap = argparse.ArgumentParser(prog="pourit-eval", description=__doc__.split("\n")[0])
    ap.add_argument("model", help="checkpoint .pt (torch) or exported .onnx (onnxruntime only)")
    ap.add_argument("--data", default=None, help="dataset root with seen/ and unseen/ (or a domain dir)")
    ap.add_argument("--splits", default="seen/test,unseen/test", help="comma separated domain/split")
    ap.add_argument("--real", default=None, help="directory with real *_rgb.png + *_mask.png (+ pose txt)")
    ap.add_argument("--full-masks", default=None,
                    help="directory with hand-labelled full-stream masks <frame>_fullmask.png (data/real)")
    ap.add_argument("--composites", default=None,
                    help="a composite domain directory (pourit-render --backgrounds): its test split is scored "
                         "as composites/test")
    ap.add_argument("--out", default=None, help="JSON report path (default: print)")
    ap.add_argument("--grid", default=None, help="picture grid PNG path")
    ap.add_argument("--flip", action="store_true", help="flip test-time augmentation")
    ap.add_argument("--par", action="store_true", help="pixel-adaptive refinement (PAR) of the CAM on the crop")
    ap.add_argument("--limit", type=int, default=0, help="frames per split (0 = all)")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    pred = load_predictor(a.model, a.threads)
    report = {"model": os.path.abspath(a.model), "input_size": pred.size, "preprocessing": pred.mode,
              "roi": pred.roi, "flip_tta": a.flip, "par": a.par,
              "sigmas": list(SIGMAS), "splits": {}}
    rows = []
    if a.data:
        for ds in [x for x in a.splits.split(",") if x.strip()]:
            dom, split = ds.split("/")
            root = os.path.join(a.data, dom) if os.path.isdir(os.path.join(a.data, dom)) else a.data
            val = (root, "val") if split != "val" and os.path.exists(os.path.join(root, "val.txt")) else None
            r, samples, res = evaluate_split(pred, root, split, a.flip, a.limit, val, par=a.par)
            report["splits"][ds] = r
            m = r["model"]
            print(f"{ds}: mIoU(0.5/0.7 mean) {100 * m['miou_mean_0.5_0.7']:.1f}  "
                  f"@0.5 {100 * m['sigma_0.5']['miou']:.1f} @0.7 {100 * m['sigma_0.7']['miou']:.1f} "
                  f"@0.9 {100 * m['sigma_0.9']['miou']:.1f} | cls F1 {r['classifier']['f1']:.3f} | "
                  f"baselines bg {100 * r['baselines']['all_background']['miou']:.1f} "
                  f"thr {100 * r['baselines']['threshold']['miou']:.1f} | ungated CAM "
                  f"{100 * r['cam_diagnostics']['ungated']['miou_mean_0.5_0.7']:.1f}")
            pos = [i for i, s in enumerate(samples) if s["mask"].any()][:4]
            neg = [i for i, s in enumerate(samples) if not s["mask"].any()][:2]
            pick = pos + neg
            rows += grid_rows([samples[i] for i in pick], [res[i] for i in pick], n=len(pick))
    if a.composites:
        root = a.composites
        val = (root, "val") if os.path.exists(os.path.join(root, "val.txt")) and open(os.path.join(root, "val.txt")).read().strip() else None
        r, samples, res = evaluate_split(pred, root, "test", a.flip, a.limit, val, par=a.par)
        report["splits"]["composites/test"] = r
        m = r["model"]
        print(f"composites/test: mIoU(0.5/0.7 mean) {100 * m['miou_mean_0.5_0.7']:.1f} | cls F1 {r['classifier']['f1']:.3f}")
        pos = [i for i, s in enumerate(samples) if s["mask"].any()][:3]
        rows += grid_rows([samples[i] for i in pos], [res[i] for i in pos], n=len(pos))
    if a.real:
        rr = evaluate_real(pred, a.real, full_masks_dir=a.full_masks, flip=a.flip, par=a.par)
        for k, v in rr.items():
            s, r = v.pop("_sample")
            rows += grid_rows([s], [r], n=1)
            extra = (f", vs full-stream mask {100 * v['iou_vs_full']:.1f}, lowest point error "
                     f"{v.get('lowest_error_mm', float('nan')):.1f} mm" if "iou_vs_full" in v else "")
            print(f"real {k}: IoU vs reference mask {100 * v['iou_vs_reference']:.1f}{extra} (logit {v['logit']:.2f})")
        report["real_frames"] = rr
        if rr:
            report["real_frames_mean_iou"] = float(np.mean([v["iou_vs_reference"] for v in rr.values()]))
    if a.grid and rows:
        g = Image.new("RGB", (rows[0].width, sum(r.height for r in rows)))
        y = 0
        for r in rows:
            g.paste(r, (0, y))
            y += r.height
        os.makedirs(os.path.dirname(os.path.abspath(a.grid)), exist_ok=True)
        g.save(a.grid)
    txt = json.dumps(report, indent=1, sort_keys=True, default=float)
    if a.out:
        os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
        with open(a.out, "w") as f:
            f.write(txt + "\n")
    else:
        print(txt)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
