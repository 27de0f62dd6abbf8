#!/bin/sh
# Reproduces models/pourit-b0.onnx and models/pourit-b0.eval.json (CPU, 1 thread per process).
# Run from the repository root after the one-command setup (python/train/README.md).
# Times on the 2-core development machine (with a concurrent Rust build): render ~25 min,
# phase 1 ~13 min, phase 2 ~20 min, phase 3 ~25 min, evaluation/export ~10 min.
#
# The schedule is the one actually run: phase 1 (L_cls) was started with a 2400-iteration poly
# schedule and stopped at iteration 800; phases 2 and 3 resume it with a 3600-iteration schedule
# (so the LR jumps from 0.667 to 0.778 of the base at iteration 800). Phase 2 is the cls-only
# ablation; phase 3 (the shipped model) resumes phase 2 at iteration 2000, where both runs are
# identical, and adds 0.2 (L_pos + L_neg). Both stop at iteration 2800 of the 3600-iteration
# schedule (the CPU time ran out; LR at the stop = 0.22 of the base): the same budget.
# Phases 2 and 3 ran in parallel (1 thread each).
set -eu
PY=${PY:-.venv/bin}
DATA=${DATA:-out/synth-v1}
EX=${EX:-../shared/data/pourit-examples}
P1=out/runs/b0-warmup
ABL=out/runs/b0-clsonly
RUN=out/runs/b0-contrast
COMMON="--data $DATA --domain seen --backbone mit_b0 --input-size 256 --mode roi --batch-size 8 \
  --lr 5e-4 --warmup-iters 100 --train-norms --seed 1 --threads 1 --no-progress"

# 0. the synthetic benchmark (seen train/val/test, unseen val/test), byte-identical for seed 1
[ -f "$DATA/dataset.json" ] || "$PY/pourit-render" --out "$DATA" --seed 1 \
  --counts "seen:train=1800,val=150,test=300;unseen:val=150,test=300" --no-progress
# 1. L_cls only, iterations 0-800
"$PY/pourit-train" $COMMON --out $P1 --iters 2400 --contrast-start 800 --save-at 800 --stop-at 800
# 2. the cls-only ablation, 800-3600 (keeps its iteration-2000 checkpoint)
"$PY/pourit-train" $COMMON --out $ABL --iters 3600 --contrast-start 2000 --resume $P1/ckpt_iter800.pt \
  --cls-only --save-at 2000 --stop-at "${STOP:-2800}"
# 3. the shipped model: from the ablation's iteration 2000, L_cls + w (L_pos + L_neg), 2000-3600
"$PY/pourit-train" $COMMON --out $RUN --iters 3600 --contrast-start 2000 --resume $ABL/ckpt_iter2000.pt \
  --contrast-weight "${CW:-0.2}" --stop-at "${STOP:-2800}"
# 4. export (int8-packed weights), evaluate the exported file (what ships), re-export with the numbers
mkdir -p models
"$PY/pourit-export" $RUN/ckpt_last.pt --out models/pourit-b0.onnx --real "$EX" --data "$DATA"
"$PY/pourit-eval" models/pourit-b0.onnx --data "$DATA" --splits seen/test,unseen/test --real "$EX" \
  --out models/pourit-b0.eval.json --grid out/eval-grid-b0.png
"$PY/pourit-export" $RUN/ckpt_last.pt --out models/pourit-b0.onnx --eval-json models/pourit-b0.eval.json \
  --real "$EX" --data "$DATA"
# 5. the ablation's numbers (same procedure on its exported file)
"$PY/pourit-export" $ABL/ckpt_last.pt --out out/pourit-b0-clsonly.onnx --real "$EX" --data "$DATA"
"$PY/pourit-eval" out/pourit-b0-clsonly.onnx --data "$DATA" --splits seen/test,unseen/test --real "$EX" \
  --out out/eval-b0-clsonly.json
