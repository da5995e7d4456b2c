#!/usr/bin/env bash
# Trains QuadBEV end to end and scores it against ground truth:
#   1. `quadbev dataset`: TRAIN training scenes (seeds from 100000), 8 validation and 8 held-out
#      test scenes, FRAMES frames each, images + depth maps + every ground truth;
#   2. `quadbev export-onnx`: the reference ONNX the trainer reads the pool tables from;
#   3. train/quadbev_train.train with RECIPE and STEPS (tools/setup-torch-venv.sh makes the venv);
#   4. `quadbev eval` of the trained weights (float and INT8) on the held-out scenes, and the loss
#      curves (plot.py).
# Everything goes to OUT (default target/train/PRESET-RECIPE). Env: PRESET (tiny), TRAIN (300),
# FRAMES (8), RECIPE (progressive), STEPS (per stage, "1500,1000,2000"), BATCH (4), LR_SCALE (10),
# BDA (1: BEV flip augmentation, train.py --bda; default 0), IMAGE_AUG (K > 0: image resize /
# crop jitter through K jittered rigs, quadbev_train/image_aug.py; default 0), EVAL_SCENES (30000..30016),
# QUADBEV (the CLI; default: cargo run --release).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PRESET="${PRESET:-tiny}"
TRAIN="${TRAIN:-300}"
FRAMES="${FRAMES:-8}"
RECIPE="${RECIPE:-progressive}"
STEPS="${STEPS:-1500,1000,2000}"
BATCH="${BATCH:-4}"
LR_SCALE="${LR_SCALE:-10}"
BDA="${BDA:-0}"
aug=()
[[ "$BDA" == 1 ]] && aug=(--bda)
IMAGE_AUG="${IMAGE_AUG:-0}"
EVAL_SCENES="${EVAL_SCENES:-30000..30016}"
OUT="${OUT:-$root/target/train/$PRESET-${RECIPE//:/-}}"
py="$root/.venv-torch/bin/python"
if [[ -n "${QUADBEV:-}" ]]; then
  read -r -a qb <<<"$QUADBEV"
else
  cargo build --release --quiet --manifest-path "$root/Cargo.toml" -p quadbev-host --bin quadbev
  qb=("$root/target/release/quadbev")
fi
mkdir -p "$OUT"
data="$OUT/../data-$PRESET-$TRAIN-$FRAMES"
if [[ ! -f "$data/dataset.json" ]]; then
  "${qb[@]}" dataset --preset "$PRESET" --train "$TRAIN" --val 8 --test 8 --frames "$FRAMES" --out "$data"
fi
"${qb[@]}" export-onnx --preset "$PRESET" --out "$OUT/ref.onnx"
if [[ "$IMAGE_AUG" -gt 0 ]]; then
  # The jittered rigs, and each one's pool tables as the engine builds them for that rig.
  rm -rf "$OUT/image_aug"
  (cd "$root/train" && "$py" -m quadbev_train.image_aug --data "$data" --variants "$IMAGE_AUG" --out "$OUT/image_aug")
  for ((v = 1; v <= IMAGE_AUG; v++)); do
    "${qb[@]}" export-onnx --preset "$PRESET" --weights synthetic --rig "$OUT/image_aug/rig_$v.json" \
      --out "$OUT/image_aug/ref_$v.onnx"
  done
  aug+=(--image-aug "$OUT/image_aug")
fi
(cd "$root/train" && "$py" -m quadbev_train.train --data "$data" --reference "$OUT/ref.onnx" --out "$OUT" \
  --recipe "$RECIPE" --steps "$STEPS" --batch "$BATCH" --lr-scale "$LR_SCALE" "${aug[@]}" --print-every 100)
(cd "$root/train" && "$py" -m quadbev_train.plot --out "$OUT/loss_curves.png" "$OUT")
"${qb[@]}" eval --preset "$PRESET" --weights "$OUT/weights.safetensors" --scenes "$EVAL_SCENES" --json > "$OUT/eval.json"
"${qb[@]}" eval --preset "$PRESET" --weights "$OUT/weights.safetensors" --scenes "$EVAL_SCENES" | tee "$OUT/eval.txt"
