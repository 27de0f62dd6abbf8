"""Parity of the Rust runtime (`pourit-cli infer --dump`) with the Python package's (pourit_train)
preprocessing and onnxruntime-from-Python, on the real example frames and on synthetic frames:

* network input tensor within 1e-5;
* raw CAM within 1e-4, image CAM within 1e-4;
* masks equal except where the CAM lies within 1e-4 of sigma.

Needs the Rust binary (``POURIT_CLI``; the tests never build it) and the model (``POURIT_MODEL``,
default the shipped ``models/pourit-lite0.onnx``). ``scripts/test.sh`` builds the binary first,
exports ``POURIT_CLI`` and sets ``POURIT_REQUIRE_RUST=1`` so that a missing binary or model fails
instead of skipping.
"""

from __future__ import annotations

import glob
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import examples_dir
from rust_tools import REPO, binary, ort_library, require
from PIL import Image

from pourit_train.camproc import normalize_cam
from pourit_train.evaluate import OnnxPredictor, box_for
from pourit_train.frames import write_example_layout
from pourit_train.preprocess import crop_resize, normalize_image, paste_back

SIGMA = 0.7


@pytest.fixture(scope="module")
def cli() -> Path:
    return binary("POURIT_CLI", "pourit-cli binary")


def run_rust(cli: Path, model: Path, stem: str, dump: Path, flip: bool = False) -> dict:
    cmd = [str(cli), "infer", "--image", f"{stem}_rgb.png", "--model", str(model), "--intrinsics", f"{stem}_camK.txt",
           "--object-pose", f"{stem}_Tobj2cam.txt", "--hand-eye", f"{stem}_Tcam2base.txt", "--dump", str(dump)]
    if flip:
        cmd.append("--flip-tta")
    env = dict(os.environ, ORT_DYLIB_PATH=ort_library())
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    index = json.loads((dump / "dump.json").read_text())

    def load(key, dtype):
        spec = index[key]
        return np.fromfile(dump / spec["file"], dtype=dtype).reshape(spec["shape"])

    return {"index": index, "input": load("input", "<f4"), "cam_raw": load("cam_raw", "<f4"),
            "image_cam": load("image_cam", "<f4"), "mask": load("mask", "u1").astype(bool), "report": json.loads(r.stdout)}


def python_side(pred: OnnxPredictor, stem: str, flip: bool = False) -> dict:
    s = {"rgb": np.asarray(Image.open(f"{stem}_rgb.png").convert("RGB")), "K": np.loadtxt(f"{stem}_camK.txt"),
         "camera_from_source": np.loadtxt(f"{stem}_Tobj2cam.txt"), "base_from_camera": np.loadtxt(f"{stem}_Tcam2base.txt")}
    H, W = s["rgb"].shape[:2]
    box = box_for(pred, s)
    x = normalize_image(crop_resize(s["rgb"], box, pred.size, pred.size))[None]
    cam, logit = pred(x)
    if flip:
        cam_f, _ = pred(np.ascontiguousarray(x[..., ::-1]))
        cam = np.maximum(cam, cam_f[..., ::-1])
    # The image CAM without the class gate (Rust gates in the mask stage, not in the picture).
    cam_img = paste_back(normalize_cam(cam[0, 0], pred.size, pred.size, None), box, W, H)
    return {"box": box, "input": x[0], "cam_raw": cam[0, 0], "logit": float(logit[0, 0]), "image_cam": cam_img}


def frames_under_test(real_dir: str | None, tmp: Path) -> list[str]:
    stems = []
    if real_dir:
        stems += sorted(p[: -len("_rgb.png")] for p in glob.glob(os.path.join(real_dir, "*_rgb.png")))
    stems += write_example_layout(str(tmp / "synth"), 3)
    return stems


@pytest.mark.parametrize("flip", [False, True])
def test_rust_matches_python(cli, model, tmp_path, flip):
    check_parity(cli, model, tmp_path, flip)


def test_rust_matches_python_with_the_previous_mit_model(cli, tmp_path):
    """The runtime runs either backbone: the previous shipped MiT-B0 (output stride 16) too."""
    mit = REPO / "models/pourit-b0.onnx"
    require("previous ONNX model", mit)
    check_parity(cli, mit, tmp_path, False)


def check_parity(cli, model, tmp_path, flip):
    real_dir = examples_dir()
    if not os.path.isdir(real_dir):
        if os.environ.get("POURIT_REQUIRE_RUST") == "1":
            pytest.fail(f"real example frames not found at {real_dir} (set POURIT_EXAMPLES)")
        real_dir = None
    pred = OnnxPredictor(str(model), threads=1)
    report = []
    stems = frames_under_test(real_dir, tmp_path)
    assert len(stems) >= 3
    for k, stem in enumerate(stems):
        rust = run_rust(cli, model, stem, tmp_path / f"dump{k}", flip=flip)
        py = python_side(pred, stem, flip=flip)
        np.testing.assert_allclose(rust["index"]["crop_box"], py["box"], rtol=0, atol=1e-9)
        d_in = float(np.abs(rust["input"] - py["input"]).max())
        d_cam = float(np.abs(rust["cam_raw"] - py["cam_raw"]).max())
        d_img = float(np.abs(rust["image_cam"] - py["image_cam"]).max())
        assert abs(rust["index"]["logit"] - py["logit"]) <= 1e-4, stem
        assert d_in <= 1e-5, f"{stem}: input tensor differs by {d_in}"
        assert d_cam <= 1e-4, f"{stem}: raw CAM differs by {d_cam}"
        assert d_img <= 1e-4, f"{stem}: image CAM differs by {d_img}"
        # Masks: Rust's thresholded CAM (before its component filter) vs Python's, gated by the class.
        positive = py["logit"] > 0
        m_rust = (rust["image_cam"] >= SIGMA) & positive
        m_py = (py["image_cam"] > SIGMA) & positive
        near = np.abs(py["image_cam"] - SIGMA) <= 1e-4
        assert not np.any((m_rust != m_py) & ~near), f"{stem}: masks differ away from sigma"
        # The pipeline's final mask is a subset of the thresholded one (component filter).
        assert not np.any(rust["mask"] & ~m_rust)
        report.append((Path(stem).name, d_in, d_cam, d_img))
    print("\nparity (flip=%s): frame, max|d input|, max|d raw CAM|, max|d image CAM|" % flip)
    for row in report:
        print("  %-16s %.2e %.2e %.2e" % row)


def _tiny_onnx(path: Path, metadata: dict[str, str], input_shape=(1, 3, 32, 32), names=("image", "cam", "logit")):
    """A small valid ONNX graph (ReduceMean-based) with the given metadata, for error cases."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info(names[0], TensorProto.FLOAT, list(input_shape))
    cam = helper.make_tensor_value_info(names[1], TensorProto.FLOAT, None)
    logit = helper.make_tensor_value_info(names[2], TensorProto.FLOAT, None)
    axes = helper.make_tensor("axes", TensorProto.INT64, [2], [2, 3])
    nodes = [
        helper.make_node("ReduceMean", [names[0], "axes"], ["m"], keepdims=1),
        helper.make_node("ReduceMean", ["m", "axes"], [names[2] + "_4d"], keepdims=1),
        helper.make_node("Flatten", [names[2] + "_4d"], [names[2]], axis=1),
        helper.make_node("Identity", [names[0]], [names[1]]),
    ]
    graph = helper.make_graph(nodes, "tiny", [x], [cam, logit], initializer=[axes])
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    m.ir_version = 9
    for k, v in metadata.items():
        m.metadata_props.add(key=k, value=v)
    onnx.save(m, str(path))


GOOD_META = {"pourit.format_version": "1", "pourit.input_size": "32x32", "pourit.mean": "[123.675, 116.28, 103.53]",
             "pourit.std": "[58.395, 57.12, 57.375]", "pourit.output_stride": "16", "pourit.preprocessing": "letterbox"}


@pytest.mark.parametrize("case", ["no_metadata", "wrong_version", "wrong_input_shape", "wrong_output_name", "garbage", "missing"])
def test_bad_models_are_named_errors(cli, tmp_path, real_dir, case):
    bad = tmp_path / f"{case}.onnx"
    needle = {"no_metadata": "pourit.format_version", "wrong_version": "format_version", "wrong_input_shape": "input `image`",
              "wrong_output_name": "no output named `cam`", "garbage": "cannot load", "missing": "no such file"}[case]
    if case == "no_metadata":
        _tiny_onnx(bad, {})
    elif case == "wrong_version":
        _tiny_onnx(bad, {**GOOD_META, "pourit.format_version": "7"})
    elif case == "wrong_input_shape":
        _tiny_onnx(bad, GOOD_META, input_shape=(1, 3, 64, 64))
    elif case == "wrong_output_name":
        _tiny_onnx(bad, GOOD_META, names=("image", "heatmap", "logit"))
    elif case == "garbage":
        bad.write_bytes(b"not an onnx file")
    stem = os.path.join(real_dir, "scene1_000248")
    cmd = [str(cli), "infer", "--image", f"{stem}_rgb.png", "--model", str(bad), "--intrinsics", f"{stem}_camK.txt",
           "--object-pose", f"{stem}_Tobj2cam.txt", "--hand-eye", f"{stem}_Tcam2base.txt"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, ORT_DYLIB_PATH=ort_library()), timeout=120)
    assert r.returncode == 2, (case, r.returncode, r.stderr)
    assert str(bad) in r.stderr and needle in r.stderr, (case, r.stderr)
    assert "panicked" not in r.stderr


def test_missing_runtime_library_is_a_named_error(cli, model, tmp_path, real_dir):
    stem = os.path.join(real_dir, "scene1_000248")
    cmd = [str(cli), "infer", "--image", f"{stem}_rgb.png", "--model", str(model), "--intrinsics", f"{stem}_camK.txt",
           "--hand-eye", f"{stem}_Tcam2base.txt", "--onnxruntime-lib", str(tmp_path / "libonnxruntime.so.404")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "libonnxruntime.so.404" in r.stderr and "no such file" in r.stderr, r.stderr
    env = {k: v for k, v in os.environ.items() if k != "ORT_DYLIB_PATH"}
    r = subprocess.run(cmd[:-2], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 2 and "ORT_DYLIB_PATH" in r.stderr, r.stderr
    # A file that is not a shared library.
    fake = tmp_path / "libonnxruntime.so.1"
    fake.write_bytes(b"\x7fELF nope")
    r = subprocess.run(cmd[:-1] + [str(fake)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and str(fake) in r.stderr and "panicked" not in r.stderr, r.stderr


def test_cuda_request_falls_back_to_cpu_with_a_warning(cli, model, tmp_path, real_dir):
    """This machine's ONNX Runtime has no CUDA: asking for it must still run, on CPU, and say so."""
    stem = os.path.join(real_dir, "scene1_000248")
    cmd = [str(cli), "infer", "--image", f"{stem}_rgb.png", "--model", str(model), "--intrinsics", f"{stem}_camK.txt",
           "--object-pose", f"{stem}_Tobj2cam.txt", "--hand-eye", f"{stem}_Tcam2base.txt", "--provider", "cuda", "--threads", "1"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, ORT_DYLIB_PATH=ort_library()), timeout=120)
    assert r.returncode == 0, r.stderr
    assert "falling back to CPU" in r.stderr, r.stderr
    assert json.loads(r.stdout)["model"]["provider"] == "cpu"
