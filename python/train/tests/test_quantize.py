"""pourit-quantize: static int8 QDQ quantisation of the shipped model.

Calibrated on a few frames of the package's own renderer (the ``tiny_synth`` fixture's seen/train
split, through the CLI's reader), then checked against ground truth that does not come from the
quantiser: the graph itself (QuantizeLinear / DequantizeLinear nodes, int8 weights behind every
Conv, no weight Cast left), the input model's metadata, and the fp32 model's own CAM and logit on
the real example frames (the same crop and normalisation as ``pourit-eval``)."""

import glob
import json
import os
from pathlib import Path

import numpy as np
import pytest

SHIPPED = Path(__file__).resolve().parents[3] / "models" / "pourit-lite0.onnx"


@pytest.fixture(scope="module")
def quantized(tmp_path_factory, tiny_synth):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime.quantization")
    if not SHIPPED.exists():
        pytest.skip(f"{SHIPPED} missing")
    from pourit_train.quantize import main

    out = tmp_path_factory.mktemp("quant") / "m.int8.onnx"
    # the dataset root: the CLI finds seen/train.txt below it
    assert main([str(SHIPPED), "--calib", tiny_synth, "--frames", "6", "--out", str(out)]) == 0
    return str(out)


def real_samples(real_dir):
    from PIL import Image

    out = []
    for p in sorted(glob.glob(os.path.join(real_dir, "*_rgb.png"))):
        stem = p[: -len("_rgb.png")]
        out.append({"rgb": np.asarray(Image.open(p).convert("RGB")), "K": np.loadtxt(stem + "_camK.txt"),
                    "camera_from_source": np.loadtxt(stem + "_Tobj2cam.txt"),
                    "base_from_camera": np.loadtxt(stem + "_Tcam2base.txt")})
    assert out
    return out


def test_graph_is_qdq_with_int8_conv_weights(quantized):
    import onnx
    from onnx import TensorProto

    g = onnx.load(quantized).graph
    ops = [n.op_type for n in g.node]
    assert ops.count("QuantizeLinear") > 20 and ops.count("DequantizeLinear") > 40
    assert "Cast" not in ops  # the export's Cast+Mul weight dequantisation was folded
    inits = {i.name: i for i in g.initializer}
    producer = {o: n for n in g.node for o in n.output}
    convs = [n for n in g.node if n.op_type == "Conv"]
    assert len(convs) == 53
    for c in convs:
        dq = producer[c.input[1]]
        assert dq.op_type == "DequantizeLinear", c.name
        w = inits[dq.input[0]]
        assert w.data_type == TensorProto.INT8, c.name
        scale = onnx.numpy_helper.to_array(inits[dq.input[1]])
        assert scale.size == w.dims[0], f"{c.name}: per-channel scales expected"  # one per output channel
    # activations: uint8, asymmetric, as requested
    img_q = next(n for n in g.node if n.op_type == "QuantizeLinear" and n.input[0] == "image")
    assert inits[img_q.input[2]].data_type == TensorProto.UINT8


def test_metadata_preserved(quantized):
    import onnx

    src = {p.key: p.value for p in onnx.load(str(SHIPPED)).metadata_props}
    q = {p.key: p.value for p in onnx.load(quantized).metadata_props}
    from pourit_train.quantize import FP32_ONLY

    for k, v in src.items():
        if k == "pourit.weights":
            assert q[k] != v and "int8" in q[k] and "QDQ" in q[k], q[k]
        elif k in FP32_ONLY:
            assert k not in q, k  # the fp32 file's own figures
        else:
            assert q.get(k) == v, k
    assert q["pourit.source_eval"] == src["pourit.eval"]
    assert q["pourit.precision"] == "int8"
    rec = json.loads(q["pourit.quantization"])
    assert rec["method"] == "minmax" and rec["frames"] == 6 and rec["format"] == "QDQ"
    assert rec["calibration"]["split"] == "train"


def agreement(real_dir, model):
    """Per real frame: (fp32 crop, int8 crop, fp32 logit, int8 logit, CAM correlation, mask IoU at
    sigma 0.5 and 0.7) of ``model`` against the fp32 model."""
    from pourit_train.evaluate import OnnxPredictor, infer

    samples = real_samples(real_dir)
    ref = infer(OnnxPredictor(str(SHIPPED)), samples)
    got = infer(OnnxPredictor(str(model)), samples)
    out = []
    for (c0, l0, b0, u0), (c1, l1, b1, u1) in zip(ref, got):
        ious = []
        for sigma in (0.5, 0.7):
            m0, m1 = u0 > sigma, u1 > sigma
            assert m0.sum() > 200
            ious.append((m0 & m1).sum() / (m0 | m1).sum())
        # normalised CAM in image pixels, before the class gate
        out.append((b0, b1, l0, l1, np.corrcoef(u0.ravel(), u1.ravel())[0, 1], ious))
    return out


# Bounds from measurements (2026-12-17, onnxruntime 1.32): the 6-frame minmax calibration of the
# fixture gives CAM correlation 0.977 / 0.980 and mask IoU 0.82-0.93; the shipped model (64 frames,
# percentile) 0.983 / 0.985 and 0.85-0.94. A broken calibration (the entropy method on these six
# frames) gives 0.39-0.44 and fails both.
def test_cam_and_logit_agree_with_fp32_on_real_frames(quantized, real_dir):
    for b0, b1, l0, l1, corr, ious in agreement(real_dir, quantized):
        assert b0 == b1  # same crop: the int8 model keeps the preprocessing metadata
        assert np.sign(l0) == np.sign(l1) and l0 > 0
        assert corr >= 0.96, corr
        assert min(ious) >= 0.75, ious


def test_the_shipped_int8_model_agrees_closer(real_dir):
    shipped_int8 = SHIPPED.with_name("pourit-lite0.int8.onnx")
    if not shipped_int8.exists():
        pytest.skip(f"{shipped_int8} missing")
    for b0, b1, l0, l1, corr, ious in agreement(real_dir, shipped_int8):
        assert b0 == b1 and np.sign(l0) == np.sign(l1) and l0 > 0
        assert corr >= 0.975, corr
        assert min(ious) >= 0.8, ious


def test_refuses_test_split(tmp_path):
    from pourit_train.quantize import main

    with pytest.raises(SystemExit):
        main([str(SHIPPED), "--calib", str(tmp_path), "--split", "test", "--out", str(tmp_path / "x.onnx")])
