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
mkdir -p "$WORK" "$REF"

# 1. Data: 20 min of expert driving in each training world (never the held-out one).
$BIN/monet-ros collect --world env1 --minutes 20 --seed 1 --out "$WORK/bags/env1_s1" --quiet
$BIN/monet-ros collect --world env2 --minutes 20 --seed 2 --out "$WORK/bags/env2_s2" --quiet
$BIN/monet-ros build-dataset "$WORK/bags/env1_s1" "$WORK/bags/env2_s2" --out "$WORK/ds" \
    --hash stat --quiet

# 2. Train MoNet (paper architecture; a short CPU schedule instead of 650k steps at batch 512):
#    2000 steps of a 3000-step cosine schedule on the first data set ...
$BIN/monet-ros train --config config/train.yaml --data "$WORK/ds" --out "$WORK/run" --quiet \
    -o batch_size=32 -o max_steps=3000 -o stop_step=2000 -o eval_every=250 \
    -o checkpoint_every=250 -o val_batch_size=64 -o max_val_batches=24 \
    -o schedule.kind=cosine -o schedule.warmup_steps=100 -o schedule.final_factor=0.1 \
    -o threads=2 -o seed=0
# ... then, because the first model drove every turn but hit every box (0/7 CA on heldout),
#    12 more minutes per world with 14 boxes each, and 1500 more steps (schedule to 3500) on
#    all four recordings.
$BIN/monet-ros collect --world tools/reference_worlds/env1_boxes.yaml --minutes 12 --seed 3 \
    --out "$WORK/bags/env1b_s3" --quiet
$BIN/monet-ros collect --world tools/reference_worlds/env2_boxes.yaml --minutes 12 --seed 4 \
    --out "$WORK/bags/env2b_s4" --quiet
$BIN/monet-ros build-dataset "$WORK/bags/env1_s1" "$WORK/bags/env2_s2" "$WORK/bags/env1b_s3" \
    "$WORK/bags/env2b_s4" --out "$WORK/ds2" --hash stat --quiet
mkdir -p "$WORK/run2" && cp "$WORK/run/metrics.csv" "$WORK/run2/"
$BIN/monet-ros train --data "$WORK/ds2" --out "$WORK/run2" --quiet \
    --resume "$WORK/run/checkpoints/step_00002000.pt" -o max_steps=3500 -o stop_step=0

# 3. Ship the last checkpoint without optimizer state, and its ONNX export.
$BIN/python - "$WORK/run2/checkpoints/last.pt" "$REF/monet_ref.pt" <<'PY'
import sys
from monet_ros.model.checkpoint import load_checkpoint, save_checkpoint
ckpt = load_checkpoint(sys.argv[1])
for key in ('optimizer', 'scheduler', 'rng'):
    ckpt[key] = None
save_checkpoint(ckpt, sys.argv[2])
PY
$BIN/monet-ros export-onnx "$REF/monet_ref.pt" --out "$REF/monet_ref.onnx"

# 4. Decoder: latent decisions of the validation split with their task labels.
$BIN/monet-ros extract-features "$REF/monet_ref.pt" --data "$WORK/ds2" --split val \
    --out "$WORK/val_features.npz" --threads 2
$BIN/monet-ros fit-decoder --features "$WORK/val_features.npz" --checkpoint "$REF/monet_ref.pt" \
    --out "$REF/decoder.json" --seed 0
cp "$WORK/run2/metrics.csv" "$REF/metrics.csv"
cp "$WORK/run2/config.yaml" "$REF/train_config.yaml"
(cd "$REF" && sha256sum monet_ref.pt monet_ref.onnx decoder.json > SHA256SUMS)
cat "$REF/SHA256SUMS"
