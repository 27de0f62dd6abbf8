#!/bin/sh
# Reproduces models/pourit-b0.onnx and models/pourit-b0.eval.json (CPU, 1 thread per process).
# Run from the repository root after the one-command setup (python/train/README.md).
# Times measured on the 2-core development machine: render ~20 min, training ~40 min,
# ablation ~25 min, evaluation/export ~10 min.
set -eu
PY=${PY:-.venv/bin}
DATA=${DATA:-out/synth-v1}
EX=${EX:-../shared/data/pourit-examples}
RUN=out/runs/b0-contrast
ABL=out/runs/b0-clsonly
COMMON="--data $DATA --domain seen --backbone mit_b0 --input-size 256 --mode roi --iters 2400 --batch-size 8 \
  --lr 5e-4 --warmup-iters 100 --contrast-start 800 --train-norms --seed 1 --threads 1 --no-progress"

# 1. the synthetic benchmark (seen train/val/test, unseen val/test)
[ -f "$DATA/dataset.json" ] || "$PY/pourit-render" --out "$DATA" --seed 1 \
  --counts "seen:train=1800,val=150,test=300;unseen:val=150,test=300" --no-progress
# 2. the model: L_cls for 800 iterations, then L_cls + L_pos + L_neg (keeps the iteration-800 checkpoint)
"$PY/pourit-train" $COMMON --out $RUN --save-at 800
# 3. the ablation on the same budget: resumes the same run at iteration 800 (identical up to there), cls only
"$PY/pourit-train" $COMMON --out $ABL --resume $RUN/ckpt_iter800.pt --cls-only
# 4. export (int8-packed weights), evaluate the exported file (what ships), re-export with the numbers
mkdir -p models
"$PY/pourit-export" $RUN/ckpt_last.pt --out models/pourit-b0.onnx --real "$EX" --data "$DATA"
"$PY/pourit-eval" models/pourit-b0.onnx --data "$DATA" --splits seen/test,unseen/test --real "$EX" \
  --out models/pourit-b0.eval.json --grid out/eval-grid-b0.png
"$PY/pourit-export" $RUN/ckpt_last.pt --out models/pourit-b0.onnx --eval-json models/pourit-b0.eval.json \
  --real "$EX" --data "$DATA"
# 5. the ablation's numbers (checkpoint, torch)
"$PY/pourit-eval" $ABL/ckpt_last.pt --data "$DATA" --splits seen/test,unseen/test --real "$EX" \
  --out out/eval-b0-clsonly.json
