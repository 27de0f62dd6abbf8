"""``pourit-quantize``: static int8 quantisation (QDQ, calibrated, per-channel weights) of an
exported PourIt! ONNX model with ``onnxruntime.quantization``.

Steps:

1. Fold the weight-only int8 packing of the export (``Cast(int8) * scale`` feeding each Conv
   weight) into plain float32 initializers: onnxruntime's basic graph optimiser (constant
   folding), saved with ``SessionOptions.optimized_model_filepath``; then
   ``quant_pre_process`` (symbolic shape inference). The quantiser then sees float Conv weights.
2. Calibrate on ``--frames`` synthetic TRAINING frames (``--split train`` of the domain
   ``--calib``; never the test split), each preprocessed exactly as ``pourit-eval`` does it: the
   crop box of ``evaluate.box_for`` (ROI from the pose, letterbox without it) and
   ``preprocess.crop_resize`` + ``preprocess.normalize_image``, with the input size / mode / ROI
   read from the model's own metadata by ``evaluate.OnnxPredictor``.
3. ``quantize_static``: QDQ format, per-channel symmetric int8 weights, uint8 (default) or int8
   activations, ``reduce_range`` off; ``--exclude`` keeps named nodes in float.
4. The output carries every ``metadata_props`` entry of the input, plus ``pourit.precision`` =
   ``int8`` and ``pourit.quantization`` (JSON: method, frames, format, ...).

numpy, pillow, onnx and onnxruntime only (no torch).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

METHODS = ("minmax", "entropy", "percentile")


def fold_weights(model_in: str, model_out: str) -> None:
    """Constant-fold the export's ``Cast + Mul`` weight dequantisation into float initializers
    (onnxruntime basic optimisation level: constant folding and redundant-node elimination,
    standard ONNX ops only) and save the folded graph."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
    so.optimized_model_filepath = model_out
    so.intra_op_num_threads = 1
    ort.InferenceSession(model_in, so, providers=["CPUExecutionProvider"])


def find_domain(calib: str, split: str) -> str:
    """``calib`` is a domain directory (with ``{split}.txt``) or a dataset root holding ``seen/``."""
    for d in (calib, os.path.join(calib, "seen")):
        if os.path.exists(os.path.join(d, f"{split}.txt")):
            return d
    raise SystemExit(f"pourit-quantize: no {split}.txt in {calib} or {calib}/seen")


def pick_indices(n_total: int, n: int, seed: int) -> list[int]:
    """``n`` distinct frame indices drawn with a fixed seed (sorted, so loading is sequential)."""
    n = min(n, n_total)
    return sorted(np.random.default_rng(seed).choice(n_total, size=n, replace=False).tolist())


def network_inputs_from_samples(pred, samples) -> list[np.ndarray]:
    """The network input (1,3,S,S) float32 of each sample, as ``evaluate.infer`` builds it."""
    from .evaluate import box_for
    from .preprocess import crop_resize, normalize_image

    return [normalize_image(crop_resize(s["rgb"], box_for(pred, s), pred.size, pred.size))[None].astype(np.float32)
            for s in samples]


class FramesReader:
    """``CalibrationDataReader`` over network inputs, loaded lazily, with a tqdm bar."""

    def __init__(self, pred, load, count: int, input_name: str = "image", progress: bool = True):
        from tqdm import tqdm

        self.pred, self.load, self.count, self.input_name = pred, load, count, input_name
        self.i = 0
        self.bar = tqdm(total=count, desc="calibration", unit="frame", disable=not progress)

    def get_next(self):
        if self.i >= self.count:
            self.bar.close()
            return None
        x = network_inputs_from_samples(self.pred, [self.load(self.i)])[0]
        self.i += 1
        self.bar.update(1)
        return {self.input_name: x}

    def rewind(self):
        self.i = 0


def portable_path(path: str) -> str:
    """``path`` as the model's metadata records it: relative to the working directory when it lies
    under it (the repository, when run from there), else as given; never the machine's absolute
    path of a folder inside the project."""
    absolute, cwd = os.path.abspath(path), os.path.abspath(os.getcwd())
    return os.path.relpath(absolute, cwd) if absolute.startswith(cwd + os.sep) else path


def calibration_reader(model: str, calib: str, frames: int, split: str = "train", seed: int = 0,
                       progress: bool = True, samples=None):
    """A calibration reader over ``frames`` frames of ``calib``'s ``split`` (or over the given
    ``samples``: dicts as ``PourItSplit.load`` returns them). -> (reader, description)."""
    from .evaluate import OnnxPredictor

    pred = OnnxPredictor(model, threads=1)
    if samples is not None:
        return FramesReader(pred, lambda i: samples[i], len(samples), progress=progress), {"source": "samples"}
    from .data import PourItSplit

    domain = find_domain(calib, split)
    sp = PourItSplit(domain, split)
    idx = pick_indices(len(sp), frames, seed)
    desc = {"source": portable_path(domain), "split": split, "seed": seed,
            "positives": int(sum(1 for i in idx if (sp.items[i]["label"] or 0) > 0.5))}
    return FramesReader(pred, lambda i: sp.load(idx[i]), len(idx), progress=progress), desc


# calibrater options per method (see _fold_calibrate_quantize)
CALIB_OPTIONS = {"minmax": lambda p: {},
                 "entropy": lambda p: {"num_bins": 2048, "num_quantized_bins": 128},
                 "percentile": lambda p: {"num_bins": 2048, "percentile": p}}


def _fold_calibrate_quantize(model, out, reader, method, activations, exclude, percentile, tmp):
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.calibrate import create_calibrator, save_tensors_data
    from onnxruntime.quantization.shape_inference import quant_pre_process

    folded = os.path.join(tmp, "folded.onnx")
    prep = os.path.join(tmp, "prep.onnx")
    fold_weights(model, folded)
    g = onnx.load(folded).graph
    inits = {i.name for i in g.initializer}
    left = [n.name for n in g.node if n.op_type == "Cast" and n.input[0] in inits]
    if left:
        raise RuntimeError(f"weight dequantisation not folded: {left[:5]}")
    # symbolic shape inference cannot do ReduceMax with its axes as an input (opset 18); ONNX
    # shape inference covers every tensor of this graph (the batch stays symbolic)
    quant_pre_process(folded, prep, skip_optimization=True, skip_symbolic_shape=True)
    # Calibration runs here rather than inside quantize_static so that the histogram options reach
    # the calibrater (quantize_static does not pass num_bins / num_quantized_bins on, and its
    # entropy defaults, 128 bins for 128 quantised bins, leave a single candidate threshold: the
    # min/max range). The ranges go to quantize_static through its calibration cache file.
    # (No max_intermediate_outputs: onnxruntime's MinMax calibrater drops each full chunk instead
    # of merging it. MinMax keeps only per-tensor min/max per frame; entropy / percentile hold
    # every activation of every frame, ~25 MB a frame here.)
    cm = {"minmax": CalibrationMethod.MinMax, "entropy": CalibrationMethod.Entropy,
          "percentile": CalibrationMethod.Percentile}[method]
    copts = CALIB_OPTIONS[method](percentile)
    calibrator = create_calibrator(Path(prep), None, augmented_model_path=os.path.join(tmp, "augmented.onnx"),
                                   calibrate_method=cm, extra_options=copts)
    calibrator.collect_data(reader)
    cache = os.path.join(tmp, "calibration.json")
    save_tensors_data(calibrator.compute_data(), cache)
    del calibrator
    act = {"uint8": QuantType.QUInt8, "int8": QuantType.QInt8}[activations]
    quantize_static(prep, out, None, quant_format=QuantFormat.QDQ, per_channel=True, reduce_range=False,
                    activation_type=act, weight_type=QuantType.QInt8, nodes_to_exclude=list(exclude or []),
                    calibrate_method=cm, calibration_cache_path=cache)


def quantize(model: str, out: str, reader, method: str = "minmax", activations: str = "uint8",
             exclude: list[str] | None = None, percentile: float = 99.999, calib_desc: dict | None = None,
             frames: int | None = None, keep_temp: str | None = None, eval_report: dict | None = None) -> dict:
    """Fold, preprocess, calibrate and quantise ``model`` into ``out``; -> the
    ``pourit.quantization`` record written into the output's metadata."""
    import onnx

    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}")
    src = onnx.load(model)
    tmp = keep_temp or tempfile.mkdtemp(prefix="pourit-quant-")
    try:
        _fold_calibrate_quantize(model, out, reader, method, activations, exclude, percentile, tmp)
    finally:
        if not keep_temp:
            shutil.rmtree(tmp, ignore_errors=True)
    copts = CALIB_OPTIONS[method](percentile)
    rec = {"method": method, "frames": frames if frames is not None else getattr(reader, "count", None),
           "format": "QDQ", "weights": "int8 per-channel symmetric", "activations": activations,
           "reduce_range": False, "excluded_nodes": list(exclude or [])}
    rec.update({k: v for k, v in copts.items()})
    if calib_desc:
        rec["calibration"] = calib_desc
    q = onnx.load(out)
    set_metadata(q, int8_metadata({p.key: p.value for p in src.metadata_props}, rec, eval_report))
    q.doc_string = src.doc_string
    onnx.save(q, out)
    return rec


# Keys of the fp32 file that describe that file's weights and accuracy, not the int8 one's.
FP32_ONLY = ("pourit.weights_packed", "pourit.eval")


def int8_metadata(src: dict, rec: dict, eval_report: dict | None = None) -> dict:
    """The int8 file's metadata: every entry of the fp32 source, except that ``pourit.weights``
    describes the int8 weights, the fp32 file's packing count and accuracy are dropped (kept as
    ``pourit.source_eval``), and ``pourit.precision`` / ``pourit.quantization`` are added;
    ``pourit.eval`` is the int8 model's own when its report is given."""
    from .export import eval_summary

    md = {k: v for k, v in src.items() if k not in FP32_ONLY}
    if "pourit.eval" in src:
        md["pourit.source_eval"] = src["pourit.eval"]
    md["pourit.weights"] = f"{rec.get('weights', 'int8 per-channel symmetric')} weights, {rec.get('activations', 'uint8')} activations (static {rec.get('format', 'QDQ')} quantisation), int8 compute"
    md["pourit.precision"] = "int8"
    md["pourit.quantization"] = json.dumps(rec, sort_keys=True)
    if eval_report is not None:
        md["pourit.eval"] = json.dumps(eval_summary(eval_report), sort_keys=True)
    return md


def set_metadata(model, md: dict) -> None:
    """Replaces an ONNX model's metadata_props by ``md`` (in key order)."""
    del model.metadata_props[:]
    for k in sorted(md):
        model.metadata_props.add(key=k, value=str(md[k]))


def main(argv=None):
    ap = argparse.ArgumentParser(prog="pourit-quantize", description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("model", help="exported fp32 (or weight-only int8) ONNX model")
    ap.add_argument("--calib", required=True, help="synthetic domain dir (e.g. out/data_v2/seen) or dataset root")
    ap.add_argument("--split", default="train", help="calibration split (training frames; not test)")
    ap.add_argument("--frames", type=int, default=64, help="calibration frames")
    ap.add_argument("--method", default="minmax", choices=METHODS)
    ap.add_argument("--percentile", type=float, default=99.999, help="--method percentile: the percentile kept")
    ap.add_argument("--activations", default="uint8", choices=("uint8", "int8"))
    ap.add_argument("--exclude", default="", help="comma separated node names kept in float")
    ap.add_argument("--seed", type=int, default=0, help="frame selection seed")
    ap.add_argument("--out", default=None, help="output (default MODEL with .int8.onnx)")
    ap.add_argument("--eval-json", default=None,
                    help="pourit-eval report of this int8 model (from an earlier run: quantisation is deterministic) for its pourit.eval metadata")
    a = ap.parse_args(argv)
    if a.split == "test":
        raise SystemExit("pourit-quantize: calibrating on the test split would leak into the benchmark")
    out = a.out or os.path.splitext(a.model)[0] + ".int8.onnx"
    reader, desc = calibration_reader(a.model, a.calib, a.frames, a.split, a.seed)
    report = None
    if a.eval_json:
        with open(a.eval_json) as f:
            report = json.load(f)
    rec = quantize(a.model, out, reader, a.method, a.activations, [x for x in a.exclude.split(",") if x],
                   a.percentile, desc, frames=reader.count, eval_report=report)
    print(json.dumps({"out": out, **rec}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
