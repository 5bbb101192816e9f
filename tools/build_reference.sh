#!/usr/bin/env bash
# Rebuild the shipped reference model and decoder (monet_ros/reference/) with the project's own
# pipeline: collect expert drives in the simulator, build the dataset, train MoNet, export ONNX,
# extract latent decisions on the validation split and fit the task decoder.
# CPU only; on a 2-core machine the training step dominates (about 1 s per step at batch 32).
# Usage: tools/build_reference.sh [WORK_DIR]   (default: data/reference_build)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-data/reference_build}
BIN=.venv/bin
REF=monet_ros/reference
STEPS=${MONET_REF_STEPS:-3000}
mkdir -p "$WORK" "$REF"

# 1. Data: 20 min of expert driving in each training world (never the held-out one).
$BIN/monet-ros collect --world env1 --minutes 20 --seed 1 --out "$WORK/bags/env1_s1" --quiet
$BIN/monet-ros collect --world env2 --minutes 20 --seed 2 --out "$WORK/bags/env2_s2" --quiet
$BIN/monet-ros build-dataset "$WORK/bags/env1_s1" "$WORK/bags/env2_s2" --out "$WORK/ds" \
    --hash stat --quiet

# 2. Train MoNet (paper architecture; a short CPU schedule instead of 650k steps at batch 512).
$BIN/monet-ros train --config config/train.yaml --data "$WORK/ds" --out "$WORK/run" --quiet \
    -o batch_size=32 -o max_steps="$STEPS" -o eval_every=250 -o checkpoint_every=250 \
    -o val_batch_size=64 -o max_val_batches=24 -o schedule.kind=cosine \
    -o schedule.warmup_steps=100 -o schedule.final_factor=0.1 -o threads=2 -o seed=0

# 3. Ship the last checkpoint without optimizer state, and its ONNX export.
$BIN/python - "$WORK/run/checkpoints/last.pt" "$REF/monet_ref.pt" <<'PY'
import sys
from monet_ros.training.checkpoint import load_checkpoint, save_checkpoint
ckpt = load_checkpoint(sys.argv[1])
for key in ('optimizer', 'scheduler', 'rng'):
    ckpt[key] = None
save_checkpoint(ckpt, sys.argv[2])
PY
$BIN/monet-ros export-onnx "$REF/monet_ref.pt" --out "$REF/monet_ref.onnx"

# 4. Decoder: latent decisions of the validation split with their task labels.
$BIN/monet-ros extract-features "$REF/monet_ref.pt" --data "$WORK/ds" --split val \
    --out "$WORK/val_features.npz" --threads 2
$BIN/monet-ros fit-decoder --features "$WORK/val_features.npz" --checkpoint "$REF/monet_ref.pt" \
    --out "$REF/decoder.json" --seed 0
cp "$WORK/run/metrics.csv" "$REF/metrics.csv"
cp "$WORK/run/config.yaml" "$REF/train_config.yaml"
(cd "$REF" && sha256sum monet_ref.pt monet_ref.onnx decoder.json > SHA256SUMS)
cat "$REF/SHA256SUMS"
