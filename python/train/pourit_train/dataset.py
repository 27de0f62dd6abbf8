"""The synthetic dataset in the PourIt! layout (``render_dataset``) and the ground truth of one
rendered frame (``frame_record``), as the trainer, the evaluator and the Rust side read them.

"seen" and "unseen" splits use disjoint container shapes, container colours, liquids, wall and
table textures (``styles``). Same seed -> byte-identical files, for any number of workers.
"""

from __future__ import annotations

import json
import math
import os
import pickle

import numpy as np

from .distractors import DISTRACTOR_PROB, sample_distractors
from .frame_files import save_png, write_frame_files
from .geometry import DEFAULT_K, transform
from .lifting import gravity_in_camera, lifting_plane
from .render import render_frame
from .scene import SceneParams, sample_frame
from .seeds import keyed_rng
from .styles import LIQUID_SPLIT, SHAPES, TABLES, WALLS

RENDER_VERSION = 2


def frame_record(p: SceneParams, style: dict, geo: dict, kind: str, mask: np.ndarray, stride: int = 5) -> dict:
    """JSON-serialisable ground truth for one frame."""
    g = gravity_in_camera(p.base_from_camera)
    _, n = lifting_plane(geo["camera_from_source"], p.base_from_camera)
    rec = {
        "render_version": RENDER_VERSION,
        "kind": kind,
        "label": int(mask.any()),
        "stream_pixels": int((mask > 0).sum()),
        "image_size": [p.width, p.height],
        "camK": p.K.tolist(),
        "Tobj2cam": geo["camera_from_source"].tolist(),
        "Tcam2base": p.base_from_camera.tolist(),
        "object_frame": "origin at the container centre, +y = neck axis (bottom->mouth), z = tilt axis (lifting-plane normal before removing gravity)",
        "g_up_cam": g.tolist(),
        "lifting_plane_normal_cam": n.tolist(),
        "source": {**p.source.as_dict(), "tilt_deg": math.degrees(p.tilt), "material": style["source_material"],
                    "mouth_centre_cam": transform(geo["camera_from_source"], np.array([[0, p.source.height / 2, 0]]))[0].tolist()},
        "target": {**p.target.as_dict(), "material": style["target_material"],
                    "Ttgt2cam": geo["camera_from_target"].tolist(), "Ttgt2base": geo["base_from_target"].tolist(),
                    "frame": "origin at the container centre, axis = base +z",
                    "mouth_centre_base": [float(p.target_xy[0]), float(p.target_xy[1]), float(p.table_z + p.target.height)],
                    "mouth_centre_cam": transform(geo["camera_from_base"], np.array([[p.target_xy[0], p.target_xy[1], p.table_z + p.target.height]]))[0].tolist(),
                    "mouth_radius": p.target.mouth_radius},
        "table_z_base": p.table_z,
        "liquid": style["liquid"] if p.pouring else None,
        "style": {k: style[k] for k in ("split", "source_shape", "target_shape", "liquid", "wall", "table")},
        "pouring": bool(p.pouring),
    }
    if p.pouring:
        idx = list(range(0, len(geo["stream_base"]), stride))
        if idx[-1] != len(geo["stream_base"]) - 1:
            idx.append(len(geo["stream_base"]) - 1)
        rec["stream"] = {
            "points_cam": np.round(geo["stream_cam"][idx], 6).tolist(),
            "points_base": np.round(geo["stream_base"][idx], 6).tolist(),
            "radius_m": np.round(geo["stream_radius"][idx], 6).tolist(),
            "landing_cam": geo["landing_cam"].tolist(),
            "landing_base": geo["landing_base"].tolist(),
            "landing_kind": geo["landing_kind"],
            "v0": p.v0,
            "lip_diameter_m": p.w0,
        }
    return rec


DEFAULT_COUNTS = {"seen": {"train": 2000, "val": 150, "test": 300}, "unseen": {"train": 0, "val": 150, "test": 300}}


def _render_dataset_frame(a) -> list:
    """Render and write one planned dataset frame (and its twin). -> [(name, label, is_twin)]."""
    out, domain, split, seed, idx, pair, K, width, height, save_train_masks, distractor_prob, trickle_prob = a
    split_id = {"seen": 1, "unseen": 2}[domain]
    img_dir = os.path.join(out, domain, "JPEGImages", split)
    ann_dir = os.path.join(out, domain, "Annotations", split)
    meta_dir = os.path.join(out, domain, "Meta", split)
    name = f"{idx:06d}_rgb"
    p, style, fx_rng, kind = sample_frame(seed, domain, idx, K=K, width=width, height=height, trickle_prob=trickle_prob)
    dis = sample_distractors(keyed_rng(seed, split_id, idx, 19), width, height, distractor_prob)
    rgb, mask, geo = render_frame(p, style, fx_rng, distractors=dis, twin=pair)
    rec = frame_record(p, style, geo, kind, mask)
    rec["name"], rec["split"], rec["domain"] = name, split, domain
    rec["distractors"] = [d["kind"] for d in dis]
    done = []

    def emit(nm, im, m, r):
        save_png(os.path.join(img_dir, nm + ".png"), im)
        if split != "train" or save_train_masks:
            save_png(os.path.join(ann_dir, nm + ".png"), m)
        write_frame_files(meta_dir, nm, r, p.K, geo["camera_from_source"], p.base_from_camera)

    emit(name, rgb, mask, rec)
    done.append((name, int(rec["label"]), 0))
    if pair:
        tname = f"{idx + 1:06d}_rgb"
        trec = {k: v for k, v in rec.items() if k != "stream"}
        trec.update({"name": tname, "label": 0, "stream_pixels": 0, "kind": "twin", "twin_of": name,
                     "pouring": False, "liquid": None})
        emit(tname, geo["twin_rgb"], np.zeros_like(mask), trec)
        done.append((tname, 0, 1))
    return done


def render_dataset(out: str, seed: int = 1, counts=None, K=DEFAULT_K, width=480, height=480, progress=True,
                   save_train_masks: bool = True, pair_splits=("train",), distractor_prob: float = DISTRACTOR_PROB,
                   trickle_prob: float = 0.0,
                   workers: int = 1):
    """Write the dataset in the PourIt! layout:
    out/{seen,unseen}/JPEGImages/{split}/NNNNNN_rgb.png, Annotations/{val,test}/NNNNNN_rgb.png,
    {split}.txt (names "NNNNNN_rgb"), cls_labels_onehot.npy (pickled dict name -> float32 [0|1]),
    plus Meta/{split}/NNNNNN_rgb_{camK,Tobj2cam,Tcam2base}.txt and NNNNNN_rgb_scene.json.
    Names are unique over the splits of a domain (train, val, test numbered consecutively).
    ``save_train_masks`` also writes Annotations/train (not in the public layout; the trainer's
    optional pixel loss reads them).
    Paired renders: in the splits of ``pair_splits`` every positive frame is followed by its
    negative twin (the next name; same scene, poses, lighting, distractors and camera noise, the
    stream left out; its scene json has ``twin_of``), so that the labels differ by the liquid only.
    Distractors (cables, specular lines, reflections) appear in ``distractor_prob`` of the scenes.
    ``trickle_prob`` of the pours are trickles (``scene.sample_params``, kind "trickle"): the pour's
    first second, each with its liquid-free twin in the paired splits.
    ``workers`` > 1 renders frames in parallel processes; the files are the same for any count.
    """
    counts = counts or DEFAULT_COUNTS
    try:
        from tqdm import tqdm
    except Exception:  # pragma: no cover
        tqdm = None
    summary = {"render_version": RENDER_VERSION, "seed": seed, "counts": counts, "domains": {},
               "paired_splits": list(pair_splits), "distractor_prob": distractor_prob, "trickle_prob": trickle_prob}
    for domain in ("seen", "unseen"):
        labels = {}
        idx = 0
        dstats = {}
        for split in ("train", "val", "test"):
            n = counts.get(domain, {}).get(split, 0)
            img_dir = os.path.join(out, domain, "JPEGImages", split)
            ann_dir = os.path.join(out, domain, "Annotations", split)
            meta_dir = os.path.join(out, domain, "Meta", split)
            for d in (img_dir, meta_dir) + ((ann_dir,) if (split != "train" or save_train_masks) else ()):
                os.makedirs(d, exist_ok=True)
            names = []
            bar = tqdm(total=n, desc=f"{domain}/{split}", leave=False) if (progress and tqdm is not None and n > 0) else None
            # plan the frames first (cheap: scene sampling only), then render them in any order
            jobs = []
            written = 0
            while written < n:
                p, style, fx_rng, kind = sample_frame(seed, domain, idx, K=K, width=width, height=height, trickle_prob=trickle_prob)
                pair = split in pair_splits and written + 1 < n and kind in ("pour", "trickle")
                jobs.append((idx, pair))
                idx += 2 if pair else 1
                written += 2 if pair else 1
            args = [(out, domain, split, seed, j, pair, K, width, height, save_train_masks, distractor_prob, trickle_prob)
                    for j, pair in jobs]
            if workers > 1 and len(args) > 1:
                import multiprocessing as mp

                with mp.get_context("fork").Pool(workers) as pool:
                    results = []
                    for r in pool.imap(_render_dataset_frame, args, chunksize=4):
                        results.append(r)
                        if bar is not None:
                            bar.update(len(r))
            else:
                results = []
                for a_ in args:
                    results.append(_render_dataset_frame(a_))
                    if bar is not None:
                        bar.update(len(results[-1]))
            npos = ntwin = 0
            for r in results:
                for name, label, is_twin in r:
                    labels[name] = np.array([float(label)], dtype=np.float32)
                    names.append(name)
                    npos += label
                    ntwin += is_twin
            if bar is not None:
                bar.close()
            with open(os.path.join(out, domain, f"{split}.txt"), "w") as f:
                f.write("".join(nm + "\n" for nm in names))
            dstats[split] = {"frames": n, "positives": npos, "twins": ntwin}
        with open(os.path.join(out, domain, "cls_labels_onehot.npy"), "wb") as f:
            pickle.dump(labels, f, protocol=4)
        summary["domains"][domain] = dstats
    summary["vocabulary"] = {"shapes": SHAPES, "liquids": LIQUID_SPLIT, "walls": WALLS, "tables": TABLES}
    with open(os.path.join(out, "dataset.json"), "w") as f:
        json.dump(summary, f, indent=1, sort_keys=True)
    return summary
