#!/usr/bin/env bash
# Reproduces the shipped model models/pourit-lite0.onnx and every row of its report, on CPU
# (2 cores, no GPU): render, backgrounds, composites, train (main run, ablations, real-background
# adaptation), evaluate, export. Resumable: every stage skips what it already finished, and a
# training run interrupted mid-way continues from its last checkpoint with the same result (the
# batch, augmentation and dropout of iteration k depend only on (seed, k)).
#
# Usage (from the repository root): bash python/train/scripts/reproduce_model.sh
#   OUT=out/repro        working directory (datasets, runs, reports)
#   POURIT_EXAMPLES=...  the real example frames (default ../shared/data/pourit-examples)
#   THREADS=2            torch / onnxruntime threads
#   ITERS_MAIN=2000 ITERS_ABL=800 ITERS_ADAPT=250 WARM=300    iteration budgets
#   STAGES="render bg train ablate adapt eval export"          a subset to run
set -euo pipefail
cd "${POURIT_REPO:-$(dirname "$0")/../../..}"  # POURIT_REPO: when running a copy of this script
REPO=$PWD
PY="$REPO/.venv/bin/python"
OUT="${OUT:-out/repro}"
EX="${POURIT_EXAMPLES:-$(cd .. && pwd)/shared/data/pourit-examples}"
THREADS="${THREADS:-2}"
ITERS_MAIN="${ITERS_MAIN:-2000}"
ITERS_ABL="${ITERS_ABL:-800}"
ITERS_ADAPT="${ITERS_ADAPT:-250}"
WARM="${WARM:-300}"
STAGES="${STAGES:-render bg train adapt ablate export eval}"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"
export OMP_NUM_THREADS="$THREADS"
has() { [[ " $STAGES " == *" $1 "* ]]; }
log() { echo "== $(date +%H:%M:%S) $*"; }

SYN="$OUT/data"          # synthetic seen/unseen (train with negative twins)
BG="$OUT/bg"             # liquid-free real backgrounds (not committed: the frames' licence)
COMP="$OUT/composites"   # composites on real backgrounds
COMMON=(--backbone efficientnet_lite0 --pretrained imagenet --input-size 256 --mode roi --batch-size 8
        --lr 2e-4 --cls-lr-mult 10 --warmup-iters 100 --seed 1 --threads "$THREADS" --channels-last
        --ckpt-every 100 --log-every 10)

train_run() {  # name, extra args...
  local name=$1; shift
  local run="$OUT/runs/$name"
  mkdir -p "$run"
  if [ -f "$run/DONE" ]; then log "train $name: done"; return; fi
  local resume=()
  [ -f "$run/ckpt_last.pt" ] && resume=(--resume "$run/ckpt_last.pt")
  log "train $name"
  (cd python/train && "$PY" -m pourit_train.train "${COMMON[@]}" --out "$run" "$@" "${resume[@]}")
  touch "$run/DONE"
}

if has render; then
  if [ ! -f "$SYN/dataset.json" ]; then
    log "render synthetic dataset"
    (cd python/train && "$PY" -m pourit_train.render_cli --out "$SYN" --seed 1 --workers "$THREADS" \
      --counts "seen:train=2400,val=150,test=300;unseen:val=150,test=300")
  fi
fi

if has bg; then
  if [ -f "$EX/reference_lift.json" ] && [ ! -f "$COMP/both/dataset.json" ]; then
    log "liquid-free backgrounds from the real frames and composites"
    (cd python/train && "$PY" -m pourit_train.backgrounds from-examples --examples "$EX" --masks "$REPO/data/real" --out "$BG" >/dev/null)
    for s in scene1_000248 scene2_000246; do
      mkdir -p "$BG/$s"; cp "$BG/${s}"_*.* "$BG/$s/"
    done
    # adaptation sets: the cell's own real background(s) only: one each (leave-one-out) or both
    (cd python/train && "$PY" -m pourit_train.render_cli --backgrounds "$BG/scene1_000248" --out "$COMP/s1" --seed 11 --generic none --composite-counts "train=800")
    (cd python/train && "$PY" -m pourit_train.render_cli --backgrounds "$BG/scene2_000246" --out "$COMP/s2" --seed 12 --generic none --composite-counts "train=800")
    (cd python/train && "$PY" -m pourit_train.render_cli --backgrounds "$BG" --out "$COMP/both" --seed 13 --generic none --composite-counts "train=800")
    # the composite test split (both real backgrounds and the generic ones, its own seed)
    (cd python/train && "$PY" -m pourit_train.render_cli --backgrounds "$BG" --out "$COMP/test" --seed 21 --composite-counts "val=100,test=200")
  fi
fi

if has train; then
  # the shipped recipe: image-level L_cls + feature contrast, plus the pixel-level auxiliary loss on
  # the synthetic masks, stride-8 fused CAM
  train_run lite0-pix --data "$SYN/seen" --iters "$ITERS_MAIN" --fuse-dim 256 --contrast-start "$WARM" \
    --contrast-weight 0.3 --pixel-weight 1.0
fi

if has ablate; then
  # image-level labels only (what a user's real data has): contrast vs cls-only on the same budget,
  # identical up to the warm-up (the cls-only run resumes from the contrast run's warm-up checkpoint)
  train_run lite0-img --data "$SYN/seen" --iters "$ITERS_ABL" --fuse-dim 256 --contrast-start "$WARM" \
    --contrast-weight 0.3 --save-at "$WARM"
  if [ ! -f "$OUT/runs/lite0-cls/DONE" ]; then
    mkdir -p "$OUT/runs/lite0-cls"
    [ -f "$OUT/runs/lite0-cls/ckpt_last.pt" ] || cp "$OUT/runs/lite0-img/ckpt_iter$WARM.pt" "$OUT/runs/lite0-cls/ckpt_last.pt"
  fi
  train_run lite0-cls --data "$SYN/seen" --iters "$ITERS_ABL" --fuse-dim 256 --contrast-start "$WARM" \
    --contrast-weight 0.3 --cls-only
fi

if has adapt && [ -f "$COMP/both/dataset.json" ]; then
  # adaptation to a robot cell: fine-tune the main model on synthetic + composites on that cell's
  # backgrounds. Leave-one-out: s1 is evaluated on the scene2 frame and s2 on scene1.
  for k in s1 s2 both; do
    train_run "lite0-pix-$k" --data "$SYN/seen,$COMP/$k/realbg" --init "$OUT/runs/lite0-pix/ckpt_last.pt" \
      --iters "$ITERS_ADAPT" --warmup-iters 20 --lr 1e-4 --fuse-dim 256 --contrast-start 0 \
      --contrast-weight 0.3 --pixel-weight 1.0
  done
fi

if has export; then
  mkdir -p "$OUT/onnx"
  for r in "$OUT"/runs/*/; do
    n=$(basename "$r")
    [ -f "$r/DONE" ] || continue
    [ -f "$OUT/onnx/$n.onnx" ] && continue
    log "export $n"
    (cd python/train && "$PY" -m pourit_train.export "$r/ckpt_last.pt" --out "$OUT/onnx/$n.onnx" \
      --real "$EX" --data "$SYN" > "$OUT/onnx/$n.export.json")
  done
fi

if has eval; then
  mkdir -p "$OUT/reports"
  for m in "$OUT"/onnx/*.onnx; do
    n=$(basename "$m" .onnx)
    [ -f "$OUT/reports/$n.json" ] && continue
    log "evaluate $n"
    (cd python/train && "$PY" -m pourit_train.evaluate "$m" --data "$SYN" --splits seen/test,unseen/test \
      --composites "$COMP/test/realbg" --real "$EX" --full-masks "$REPO/data/real" --threads "$THREADS" \
      --out "$OUT/reports/$n.json" --grid "$OUT/reports/$n.grid.png")
  done
fi
if has eval; then
  R="$OUT/reports"
  # test-time options on the shipped model: flip (the runtime's model.flip_tta) and PAR (100 frames a split)
  [ -f "$R/lite0-pix.flip.json" ] || (cd python/train && "$PY" -m pourit_train.evaluate "$OUT/onnx/lite0-pix.onnx" \
    --data "$SYN" --splits seen/test,unseen/test --real "$EX" --full-masks "$REPO/data/real" --threads "$THREADS" --flip \
    --out "$R/lite0-pix.flip.json")
  for par in "" --par; do
    [ -f "$R/lite0-pix.limit100$par.json" ] || (cd python/train && "$PY" -m pourit_train.evaluate "$OUT/onnx/lite0-pix.onnx" \
      --data "$SYN" --splits seen/test,unseen/test --limit 100 --real "$EX" --full-masks "$REPO/data/real" \
      --threads "$THREADS" $par --out "$R/lite0-pix.limit100$par.json")
  done
  # the previous shipped model on the same splits
  [ -f "$R/previous-b0.json" ] || (cd python/train && "$PY" -m pourit_train.evaluate "$REPO/models/pourit-b0.onnx" \
    --data "$SYN" --splits seen/test,unseen/test --composites "$COMP/test/realbg" --real "$EX" \
    --full-masks "$REPO/data/real" --threads "$THREADS" --out "$R/previous-b0.json")
  others=()
  for f in "$R"/*.json; do
    n=$(basename "$f" .json); [ "$n" = lite0-pix ] || [ "$n" = combined ] || others+=("$n=$f")
  done
  (cd python/train && "$PY" -m pourit_train.evaluate combine "$R/lite0-pix.json" "${others[@]}" --out "$R/combined.json")
  log "shipped model report: $R/combined.json (copy to models/pourit-lite0.eval.json; export with --eval-json)"
fi
log "reproduce done: $OUT"
