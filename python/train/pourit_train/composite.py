"""Rendered streams composited onto real photographs, in the dataset layout of ``dataset.py``.

Backgrounds come in two kinds:

- posed: a liquid-free real frame (``<frame>_bg.png`` from ``backgrounds from-examples``) with its
  ``_camK``, ``_Tobj2cam`` and ``_Tcam2base`` files and optionally ``_stream.json`` (the real
  stream's lip and lowest point, lifted). The stream leaves the real container's lip and falls
  ballistically in the container's lifting plane (the plane through the object origin whose normal
  is the object's z column with its gravity component removed), so lifting the composited mask
  gives geometry consistent with the written pose files. The object frame is the renderer's: +y
  is the neck axis (bottom -> mouth), z the tilt axis. In the two real frames y points right in
  the image and about 4.6 degrees below horizontal, which matches the streams leaving rightwards
  and downwards. Per sample the pose is jittered a little (the written camera_from_source,
  ``_Tobj2cam.txt``, is the jittered one and the stream lies in its plane), the lip moves by up
  to +-1 cm, the initial velocity is the neck direction projected onto the plane with a random
  speed, the diameter is random and thins with speed (mass continuity), and the stream ends at
  the height where the real one entered the cup, or after a random drop.
- generic: texture or scene photographs without poses (scikit-image's bundled CC0 textures and a
  public-domain photograph; listed with licences in dataset.json). A synthetic source pose is made
  per sample (lip at a random plausible pixel and depth, neck tilted over the horizontal) and its
  pose files are written so the ROI crop works.

The stream's physics comes from ``stream_physics`` and its plane from ``lifting``. The liquid is
rasterised with ``raster.stream_coverage`` and composited with ``liquid.composite_liquid`` (clear
liquids refract the photograph behind them, coloured ones are blended with alpha), then the
renderer's camera effects are applied (``camera_effects``: colour gain, Gaussian blur,
sensor noise, a JPEG round trip). The label is "the mask is not empty". About half of the frames
are pours; the others are the clean background with the same effects, or with distractors (thin
bright specular lines and dark cables: thin smooth curves that are not liquid). Same seed ->
byte-identical files.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import sys

import numpy as np
from PIL import Image

from .camera_effects import camera_effects
from .distractors import draw_distractors, sample_distractors
from .frame_files import save_png, write_frame_files
from .geometry import (
    DEFAULT_BASE_FROM_CAMERA,
    DEFAULT_K,
    POSE_FILES,
    UP,
    inv_T,
    make_T,
    normalize,
    project,
    read_matrix_txt,
    rot_axis_angle,
    transform,
)
from .lifting import gravity_in_camera, lifting_plane, lifting_plane_base, onto_plane
from .liquid import LIQUIDS, composite_liquid
from .raster import stream_coverage, stream_mask
from .stream_physics import ballistic, exit_direction, jet_radius, wobble
from .styles import LIQUID_SPLIT

COMPOSITE_VERSION = 1
IMAGE_SIZE = 480  # generic backgrounds are centre-cropped to a square and resized to this
DEFAULT_DOMAIN = "realbg"
DEFAULT_COUNTS = {"train": 400, "val": 50, "test": 50}
POSITIVE_FRACTION = 0.5
DISTRACTOR_FRACTION_OF_NEGATIVES = 0.5

# stream physics (metres, seconds)
V0_RANGE_M_S = (0.15, 0.45)  # the two real streams fit ~0.22-0.27 m/s
DIAMETER_RANGE_M = (0.008, 0.016)
LIP_OFFSET_M = 0.01  # uniform +- per base axis, then projected onto the plane
POSE_JITTER_DEG = 2.0  # rotation of the written object pose about a random axis (uniform +-)
POSE_JITTER_M = 0.005  # translation of the written object pose (uniform +- per axis)
END_AT_CUP_PROB = 0.7  # otherwise the stream ends after a random drop
RANDOM_DROP_M = (0.03, 0.15)
FALLBACK_LIP_ALONG_NECK_M = 0.11  # posed background without _stream.json: lip this far along +y
FALLBACK_DROP_M = 0.09
WOBBLE_AMP_M = (0.0, 0.001)
WOBBLE_FREQ_PER_M = (80.0, 250.0)
TIME_STEP_S = 0.0005
MAX_FLIGHT_S = 0.6

# synthetic source poses for generic backgrounds
GENERIC_LIP_U = (0.3, 0.7)  # fraction of the width
GENERIC_LIP_V = (0.12, 0.4)  # fraction of the height
GENERIC_DEPTH_M = (0.4, 0.6)
GENERIC_TILT_DEG = (80.0, 110.0)  # neck from up
GENERIC_YAW_DEG = 30.0  # pour direction about the camera's sideways direction (+-)
GENERIC_LIP_ALONG_NECK_M = (0.06, 0.12)

# distractors: distractors.sample_distractors / draw_distractors (the renderer's, all kinds)

# scikit-image's bundled images that are textures or scenes (not portraits or objects)
GENERIC_BACKGROUNDS = {
    "brick": "CC0 (CC0Textures 'Bricks25'), bundled with scikit-image as skimage.data.brick",
    "grass": "CC0 (DeviantArt 'Grass 01' by linolafett), bundled with scikit-image as skimage.data.grass",
    "gravel": "CC0 (CC0Textures 'Gravel04'), bundled with scikit-image as skimage.data.gravel",
    "rocket": "public domain (SpaceX launch photo of DSCOVR), bundled with scikit-image as skimage.data.rocket",
}


def _require(path: str, what: str) -> str:
    if not os.path.exists(path):
        raise FileNotFoundError(f"{what} not found: {path}")
    return path


# ----------------------------------------------------------------------------------------------
# Backgrounds
def square_from_image(img: np.ndarray, size: int = IMAGE_SIZE) -> np.ndarray:
    """Centre square crop resized to size x size, as uint8 RGB."""
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3]
    H, W = img.shape[:2]
    s = min(H, W)
    y0, x0 = (H - s) // 2, (W - s) // 2
    im = Image.fromarray(np.ascontiguousarray(img[y0:y0 + s, x0:x0 + s]).astype(np.uint8))
    return np.asarray(im.resize((size, size), Image.BILINEAR))


def load_posed_backgrounds(directory: str) -> list:
    """Every ``<frame>_bg.png`` in ``directory`` with its pose files (all required)."""
    out = []
    for f in sorted(os.listdir(_require(directory, "backgrounds directory"))):
        if not f.endswith("_bg.png"):
            continue
        frame = f[: -len("_bg.png")]
        rec = {"name": frame, "kind": "posed", "path": os.path.join(directory, f),
               "licence": "real photograph supplied by the user (not redistributed)",
               "rgb": np.asarray(Image.open(os.path.join(directory, f)).convert("RGB"))}
        for k, suffix in POSE_FILES.items():
            rec[k] = read_matrix_txt(_require(os.path.join(directory, f"{frame}_{suffix}.txt"), f"{suffix} file for {f}"))
        sj = os.path.join(directory, f"{frame}_stream.json")
        if os.path.exists(sj):
            with open(sj) as fh:
                st = json.load(fh)
            rec["lip_base"] = np.array(st["lip"]["point_base_m"])
            rec["end_z_base"] = float(st["lowest"]["point_base_m"][2])
        else:  # from the pose alone
            base_from_source = rec["base_from_camera"] @ rec["camera_from_source"]
            rec["lip_base"] = base_from_source[:3, 3] + FALLBACK_LIP_ALONG_NECK_M * base_from_source[:3, 1]
            rec["end_z_base"] = float(rec["lip_base"][2] - FALLBACK_DROP_M)
        out.append(rec)
    return out


def load_generic_backgrounds(names) -> list:
    import skimage.data

    out = []
    for n in names:
        if n not in GENERIC_BACKGROUNDS:
            raise ValueError(f"unknown generic background {n!r}; choose from {sorted(GENERIC_BACKGROUNDS)}")
        out.append({"name": n, "kind": "generic", "path": f"skimage.data.{n}()", "licence": GENERIC_BACKGROUNDS[n],
                    "rgb": square_from_image(getattr(skimage.data, n)())})
    return out


# ----------------------------------------------------------------------------------------------
# Geometry
def jitter_pose(rng, base_from_source: np.ndarray) -> np.ndarray:
    axis = normalize(rng.normal(size=3))
    R = rot_axis_angle(axis, math.radians(rng.uniform(-POSE_JITTER_DEG, POSE_JITTER_DEG))) @ base_from_source[:3, :3]
    return make_T(R, base_from_source[:3, 3] + rng.uniform(-POSE_JITTER_M, POSE_JITTER_M, 3))


def generic_pose(rng, K: np.ndarray, base_from_camera: np.ndarray, W: int, H: int):
    """A synthetic source container for a background without poses: (base_from_source, lip_base)."""
    u, v = rng.uniform(*GENERIC_LIP_U) * W, rng.uniform(*GENERIC_LIP_V) * H
    lip_cam = rng.uniform(*GENERIC_DEPTH_M) * np.linalg.solve(K, np.array([u, v, 1.0]))
    lip = transform(base_from_camera, lip_cam[None])[0]
    side = base_from_camera[:3, 0] - np.dot(base_from_camera[:3, 0], UP) * UP  # camera +x, horizontal
    e = rot_axis_angle(UP, math.radians(rng.uniform(-GENERIC_YAW_DEG, GENERIC_YAW_DEG))) @ normalize(side)
    e = e * (1.0 if rng.random() < 0.5 else -1.0)
    tilt = math.radians(rng.uniform(*GENERIC_TILT_DEG))
    y = math.cos(tilt) * UP + math.sin(tilt) * e
    z = normalize(np.cross(UP, e)) * (1.0 if rng.random() < 0.5 else -1.0)
    x = np.cross(y, z)
    t = lip - rng.uniform(*GENERIC_LIP_ALONG_NECK_M) * y
    return make_T(np.stack([x, y, z], 1), t), lip


def ballistic_stream(lip: np.ndarray, direction: np.ndarray, v0: float, end_z: float, n: np.ndarray,
                     wobble_amp: float, wobble_freq: float, wobble_phase: float):
    """Points (base frame) of a jet leaving ``lip`` with velocity v0 * direction under gravity
    until it falls to ``end_z``, plus an in-plane wobble perpendicular to the curve (zero at the
    lip). Returns (points (N, 3), speeds (N,))."""
    ts = np.arange(0.0, MAX_FLIGHT_S, TIME_STEP_S)
    pts, speed = ballistic(lip, v0 * direction, ts)
    below = np.nonzero(pts[:, 2] <= end_z)[0]
    end = int(below[0]) if len(below) else len(ts) - 1
    pts, speed = pts[: end + 1], speed[: end + 1]
    if len(pts) > 2 and wobble_amp > 0:
        pts, _ = wobble(pts, n, wobble_amp, wobble_freq, wobble_phase)
    return pts, speed


# ----------------------------------------------------------------------------------------------
# Appearance
# ----------------------------------------------------------------------------------------------
def composite_frame(bg: dict, rng, kind: str, liquids) -> dict:
    """One frame on background ``bg``; kind in pour | clean | distractor."""
    img = bg["rgb"].astype(np.float64) / 255.0
    H, W = img.shape[:2]
    if bg["kind"] == "posed":
        K, base_from_camera = bg["camK"], bg["base_from_camera"]
        base_from_source_real = base_from_camera @ bg["camera_from_source"]
        base_from_source = jitter_pose(rng, base_from_source_real)
        lip0 = transform(base_from_source @ inv_T(base_from_source_real), bg["lip_base"][None])[0]  # the lip moves with the pose
        end_cup = bg["end_z_base"]
    else:
        K, base_from_camera = DEFAULT_K, DEFAULT_BASE_FROM_CAMERA
        base_from_source, lip0 = generic_pose(rng, K, base_from_camera, W, H)
        end_cup = None
    t, n = lifting_plane_base(base_from_source)
    camera_from_source = inv_T(base_from_camera) @ base_from_source
    rec = {"composite_version": COMPOSITE_VERSION, "kind": kind, "background": bg["name"],
           "background_kind": bg["kind"], "image_size": [W, H], "camK": np.asarray(K).tolist(),
           "Tobj2cam": camera_from_source.tolist(), "Tcam2base": np.asarray(base_from_camera).tolist(),
           "object_frame": "origin at the container centre, +y = neck axis (bottom->mouth), z = tilt axis",
           "g_up_cam": gravity_in_camera(base_from_camera).tolist(),
           "lifting_plane_normal_cam": lifting_plane(camera_from_source, base_from_camera)[1].tolist()}
    mask = np.zeros((H, W), np.uint8)
    if kind == "pour":
        lip = onto_plane(lip0 + rng.uniform(-LIP_OFFSET_M, LIP_OFFSET_M, 3), t, n)
        direction = exit_direction(base_from_source, n)
        v0 = rng.uniform(*V0_RANGE_M_S)
        w0 = rng.uniform(*DIAMETER_RANGE_M)
        if end_cup is not None and rng.random() < END_AT_CUP_PROB:
            end_z, end_kind = end_cup, "cup_mouth_height"
        else:
            end_z, end_kind = lip[2] - rng.uniform(*RANDOM_DROP_M), "random_drop"
        pts, speed = ballistic_stream(lip, direction, v0, end_z, n, rng.uniform(*WOBBLE_AMP_M),
                                      rng.uniform(*WOBBLE_FREQ_PER_M), rng.uniform(0, 2 * np.pi))
        radius = jet_radius(w0, v0, speed)
        pcam = transform(inv_T(base_from_camera), pts)
        liquid = str(rng.choice(liquids))
        cov, off, rpx = stream_coverage(K, pcam, radius, H, W)
        ang = rng.uniform(0, 2 * np.pi)
        img = composite_liquid(img, cov, off, rpx, liquid, rng, np.array([math.cos(ang), math.sin(ang)]))
        mask = stream_mask(cov)
        lip_cam = transform(inv_T(base_from_camera), lip[None])[0]
        rec["liquid"] = liquid
        rec["stream"] = {"lip_base": lip.tolist(), "lip_cam": lip_cam.tolist(),
                         "lip_uv": project(K, lip_cam[None])[0].tolist(), "v0": v0, "lip_diameter_m": w0,
                         "direction_base": direction.tolist(), "end_kind": end_kind, "end_z_base": end_z,
                         "points_base": pts.tolist(), "points_cam": pcam.tolist(), "radius_m": radius.tolist()}
    elif kind == "distractor":
        dis = sample_distractors(rng, W, H, prob=1.0)
        img = draw_distractors(img, dis)
        rec["distractors"] = [{"kind": d["kind"], "radius_px": float(d["radius"]),
                               "uv_ends": [np.asarray(d["uv"])[0].tolist(), np.asarray(d["uv"])[-1].tolist()]} for d in dis]
    rgb = camera_effects(img, rng)
    rec["label"] = int(mask.any())
    rec["stream_pixels"] = int((mask > 0).sum())
    return {"rgb": rgb, "mask": mask, "record": rec, "K": np.asarray(K), "camera_from_source": camera_from_source,
            "base_from_camera": np.asarray(base_from_camera)}


def render_composite_dataset(out: str, backgrounds_dir: str | None, seed: int = 1, counts: dict | None = None,
                             domain: str = DEFAULT_DOMAIN, generic=tuple(GENERIC_BACKGROUNDS),
                             liquids=tuple(LIQUID_SPLIT["seen"]), progress: bool = True) -> dict:
    """Write out/<domain>/{JPEGImages,Annotations,Meta}/{split}/NNNNNN_rgb*, {split}.txt,
    cls_labels_onehot.npy and out/dataset.json. Frame i draws everything from an RNG keyed by
    (seed, i): background, kind (pour with probability POSITIVE_FRACTION, else clean or with
    distractors), pose jitter, stream, liquid and camera effects."""
    counts = dict(counts or DEFAULT_COUNTS)
    bgs = (load_posed_backgrounds(backgrounds_dir) if backgrounds_dir else []) + load_generic_backgrounds(generic)
    if not bgs:
        raise ValueError("no backgrounds: give --backgrounds DIR with *_bg.png or generic names")
    for l in liquids:
        if l not in LIQUIDS:
            raise ValueError(f"unknown liquid {l!r}")
    try:
        from tqdm import tqdm
    except Exception:  # pragma: no cover
        tqdm = None
    root = os.path.join(out, domain)
    labels, stats, idx = {}, {}, 0
    for split in ("train", "val", "test"):
        n = int(counts.get(split, 0))
        dirs = [os.path.join(root, d, split) for d in ("JPEGImages", "Annotations", "Meta")]
        for d in dirs:
            os.makedirs(d, exist_ok=True)
        names, npos, used = [], 0, {}
        it = range(n)
        if progress and tqdm is not None and n:
            it = tqdm(it, desc=f"{domain}/{split}", leave=False)
        for _ in it:
            name = f"{idx:06d}_rgb"
            rng = np.random.default_rng([seed, 23, idx])
            bg = bgs[int(rng.integers(0, len(bgs)))]
            r = rng.random()
            kind = "pour" if r < POSITIVE_FRACTION else (
                "distractor" if r < POSITIVE_FRACTION + (1 - POSITIVE_FRACTION) * DISTRACTOR_FRACTION_OF_NEGATIVES
                else "clean")
            fr = composite_frame(bg, rng, kind, liquids)
            rec = {**fr["record"], "name": name, "split": split, "domain": domain}
            save_png(os.path.join(dirs[0], name + ".png"), fr["rgb"])
            save_png(os.path.join(dirs[1], name + ".png"), fr["mask"])
            write_frame_files(dirs[2], name, rec, fr["K"], fr["camera_from_source"], fr["base_from_camera"])
            labels[name] = np.array([float(rec["label"])], dtype=np.float32)
            npos += rec["label"]
            used[bg["name"]] = used.get(bg["name"], 0) + 1
            names.append(name)
            idx += 1
        with open(os.path.join(root, f"{split}.txt"), "w") as f:
            f.write("".join(nm + "\n" for nm in names))
        stats[split] = {"frames": n, "positives": npos, "per_background": dict(sorted(used.items()))}
    with open(os.path.join(root, "cls_labels_onehot.npy"), "wb") as f:
        pickle.dump(labels, f, protocol=4)
    summary = {"composite_version": COMPOSITE_VERSION, "seed": seed, "domain": domain, "counts": counts,
               "splits": stats, "liquids": list(liquids),
               "backgrounds": [{"name": b["name"], "kind": b["kind"], "path": b["path"], "licence": b["licence"]}
                               for b in bgs],
               "note": "posed backgrounds are the user's real photographs with the liquid removed; they are "
                       "read from the given directory and must not be redistributed with this dataset "
                       "unless their licence allows it"}
    with open(os.path.join(out, "dataset.json"), "w") as f:
        json.dump(summary, f, indent=1, sort_keys=True)
    return summary


def _parse_counts(s: str) -> dict:
    out = {}
    for kv in s.split(","):
        k, v = kv.split("=")
        if k.strip() not in ("train", "val", "test"):
            raise ValueError(f"unknown split {k!r} in --counts")
        out[k.strip()] = int(v)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m pourit_train.composite", description=__doc__.split("\n")[0])
    ap.add_argument("--backgrounds", default=None,
                    help="directory with <frame>_bg.png + _camK/_Tobj2cam/_Tcam2base.txt (+ _stream.json)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--counts", default=None, help='e.g. "train=400,val=50,test=50" (the default)')
    ap.add_argument("--domain", default=DEFAULT_DOMAIN, help=f"domain directory name (default {DEFAULT_DOMAIN})")
    ap.add_argument("--generic", default=",".join(GENERIC_BACKGROUNDS),
                    help=f"generic backgrounds from scikit-image, comma separated, or 'none' (default: all of "
                         f"{', '.join(GENERIC_BACKGROUNDS)})")
    ap.add_argument("--liquids", default=",".join(LIQUID_SPLIT["seen"]),
                    help="liquids to draw from (default: the seen vocabulary)")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    generic = [] if a.generic.strip().lower() in ("", "none") else [g.strip() for g in a.generic.split(",")]
    try:
        summ = render_composite_dataset(a.out, a.backgrounds, a.seed, _parse_counts(a.counts) if a.counts else None,
                                        a.domain, generic, [x.strip() for x in a.liquids.split(",")],
                                        progress=not a.no_progress)
    except (FileNotFoundError, ValueError) as e:
        print(f"{ap.prog}: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summ["splits"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
