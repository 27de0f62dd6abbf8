"""Deterministic synthetic pouring scenes with exact ground truth (numpy + pillow only).

The ``pourit-render`` command: a dataset in the PourIt! layout (``dataset.render_dataset``), one
pour over time (``--sequence``: ``sequence.render_sequence``), or the stream composited onto real
photographs (``--backgrounds``: ``composite``). Same seed -> byte-identical files.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from . import composite
from .dataset import DEFAULT_COUNTS, render_dataset
from .distractors import DISTRACTOR_PROB
from .geometry import DEFAULT_K
from .sequence import render_sequence


def _parse_counts(s: str):
    # "seen:train=2000,val=150,test=300;unseen:val=150,test=300"
    counts = {"seen": {}, "unseen": {}}
    for part in s.split(";"):
        if not part.strip():
            continue
        dom, rest = part.split(":")
        for kv in rest.split(","):
            k, v = kv.split("=")
            counts[dom.strip()][k.strip()] = int(v)
    return counts


def main(argv=None):
    ap = argparse.ArgumentParser(prog="pourit-render", description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--counts", default=None,
                    help='frames per domain/split, e.g. "seen:train=2000,val=150,test=300;unseen:val=150,test=300"')
    ap.add_argument("--scale", type=float, default=1.0, help="multiply the default counts")
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--camK", default=None, help="3x3 intrinsics txt (default: the real frames' K)")
    ap.add_argument("--sequence", action="store_true", help="render one pour over time instead of a dataset")
    ap.add_argument("--rate", type=float, default=30.0, help="sequence frame rate (Hz)")
    ap.add_argument("--dry", action="store_true", help="with --sequence: the same motion with an empty container (no liquid)")
    ap.add_argument("--duration", type=float, default=8.0, help="sequence duration (s)")
    ap.add_argument("--target-motion", default="static", choices=["static", "linear", "random"])
    ap.add_argument("--split", default="seen", choices=["seen", "unseen"], help="sequence appearance vocabulary")
    ap.add_argument("--backgrounds", default=None,
                    help="composite the stream onto real photographs instead: a directory of <frame>_bg.png with "
                         "their _camK/_Tobj2cam/_Tcam2base.txt (see pourit_train.backgrounds from-examples); the "
                         "composite options below apply (pourit_train.composite)")
    ap.add_argument("--generic", default=None, help="with --backgrounds: scikit-image backgrounds to add, or 'none'")
    ap.add_argument("--domain", default=None, help="with --backgrounds: domain directory name (default realbg)")
    ap.add_argument("--composite-counts", default=None, help='with --backgrounds: e.g. "train=400,val=50,test=50"')
    ap.add_argument("--workers", type=int, default=1, help="parallel rendering processes (same files for any count)")
    ap.add_argument("--no-pairs", action="store_true", help="no negative twins in the training split")
    ap.add_argument("--distractor-prob", type=float, default=DISTRACTOR_PROB,
                    help="fraction of scenes with distractors (cables, specular lines, reflections)")
    ap.add_argument("--trickle-prob", type=float, default=0.0,
                    help="share of the pours rendered as trickles (a pour's first second: thin, slow, just past the threshold)")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    if a.backgrounds:
        cargs = ["--backgrounds", a.backgrounds, "--out", a.out, "--seed", str(a.seed)]
        for flag, v in (("--generic", a.generic), ("--domain", a.domain), ("--counts", a.composite_counts)):
            if v is not None:
                cargs += [flag, v]
        return composite.main(cargs + (["--no-progress"] if a.no_progress else []))
    K = np.loadtxt(a.camK) if a.camK else DEFAULT_K
    if a.sequence:
        seq = render_sequence(a.out, a.seed, a.duration, a.rate, a.target_motion, a.split, K, a.width, a.height,
                              progress=not a.no_progress, dry=a.dry)
        print(json.dumps({k: seq[k] for k in ("frames", "rate_hz", "target_motion")}))
        return 0
    counts = _parse_counts(a.counts) if a.counts else {
        d: {s: int(round(v * a.scale)) for s, v in c.items()} for d, c in DEFAULT_COUNTS.items()}
    summ = render_dataset(a.out, a.seed, counts, K, a.width, a.height, progress=not a.no_progress,
                          pair_splits=() if a.no_pairs else ("train",), distractor_prob=a.distractor_prob, trickle_prob=a.trickle_prob,
                          workers=a.workers)
    print(json.dumps(summ["domains"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
