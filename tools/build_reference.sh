#!/usr/bin/env bash
# Rebuild the shipped reference model and decoder (monet_ros/reference/) with the project's own
# pipeline: collect expert drives in the simulator, build the dataset, train MoNet (3500 steps),
# fine-tune it in four stages (LGC on centred pairs, box and DAgger data), export ONNX, extract
# latent decisions on the validation split and fit the task decoder.
# CPU only; on a 2-core machine the training steps dominate (about 1 s per step at batch 32):
# about 5 hours in all, and about 90 GB of bags and shards. A rerun into the same WORK_DIR skips
# every recording, data set and training stage that is already there.
# Usage: tools/build_reference.sh [WORK_DIR]   (default: data/reference_build)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-data/reference_build}
BIN=.venv/bin
REF=monet_ros/reference
mkdir -p "$WORK" "$REF"

collect() {  # collect OUT ARGS...: record once
    local out=$1; shift
    [ -f "$out/metadata.yaml" ] || $BIN/monet-ros collect --out "$out" --quiet "$@"
}

# 1. Data: 20 min of expert driving in each training world (never the held-out one).
collect "$WORK/bags/env1_s1" --world env1 --minutes 20 --seed 1
collect "$WORK/bags/env2_s2" --world env2 --minutes 20 --seed 2
[ -f "$WORK/ds/manifest.json" ] || $BIN/monet-ros build-dataset "$WORK/bags/env1_s1" \
    "$WORK/bags/env2_s2" --out "$WORK/ds" --hash stat --quiet

# 2. Train MoNet (paper architecture; a short CPU schedule instead of 650k steps at batch 512):
#    2000 steps of a 3000-step cosine schedule on the first data set ...
[ -f "$WORK/run/checkpoints/step_00002000.pt" ] || $BIN/monet-ros train \
    --config config/train.yaml --data "$WORK/ds" --out "$WORK/run" --quiet \
    -o batch_size=32 -o max_steps=3000 -o stop_step=2000 -o eval_every=250 \
    -o checkpoint_every=250 -o val_batch_size=64 -o max_val_batches=24 \
    -o schedule.kind=cosine -o schedule.warmup_steps=100 -o schedule.final_factor=0.1 \
    -o threads=2 -o seed=0
# ... then, because the first model drove every turn but hit every box (0/7 CA on heldout),
#    12 more minutes per world with 14 boxes each, and 1500 more steps (schedule to 3500) on
#    all four recordings.
collect "$WORK/bags/env1b_s3" --world tools/reference_worlds/env1_boxes.yaml --minutes 12 --seed 3
collect "$WORK/bags/env2b_s4" --world tools/reference_worlds/env2_boxes.yaml --minutes 12 --seed 4
[ -f "$WORK/ds2/manifest.json" ] || $BIN/monet-ros build-dataset "$WORK/bags/env1_s1" \
    "$WORK/bags/env2_s2" "$WORK/bags/env1b_s3" "$WORK/bags/env2b_s4" --out "$WORK/ds2" \
    --hash stat --quiet
if [ ! -f "$WORK/run2/checkpoints/last.pt" ]; then
    mkdir -p "$WORK/run2" && cp "$WORK/run/metrics.csv" "$WORK/run2/"
    $BIN/monet-ros train --data "$WORK/ds2" --out "$WORK/run2" --quiet \
        --resume "$WORK/run/checkpoints/step_00002000.pt" -o max_steps=3500 -o stop_step=0
fi

# 3. Fine-tune (issue 10; study/NOTES.md, "The reference recipe search"): the study's data,
#    then four stages, each judged as the study judges its runs (held-out frames and the 35
#    held-out scenarios; results under $WORK/results/<stage>/). Every stage first moves h_d's
#    mean over 2000 training frames into control's bias (init_centre_latent: no action
#    changes), then trains with LGC at 0.25 on all pairs labelled on batch-centred z_p and the
#    tasks balanced, CA drawn more often. Stages 3 and 4 add DAgger drives: the previous
#    stage drives the box worlds and the expert labels (docs/model.md, "DAgger recordings").
#    About 3.5 more hours on this machine.
CA_EXTRA=1 tools/build_study_data.sh "$WORK/study"
S="$WORK/study"
stage() {  # stage NAME DATA INIT STEPS CA_WEIGHT
    local last="$WORK/stages/$1/monet-0/checkpoints/last.pt"
    [ -f "$last" ] || $BIN/monet-ros study run --config study/reference/reference.yaml \
        -o data="$2" -o heldout_data="$S/ds_heldout" -o train.init_checkpoint="$3" \
        -o train.init_centre_latent=2000 -o train.loss.lambda_lgc=0.25 \
        -o train.loss.pairing=all -o train.loss.pair_features=centred \
        -o train.max_steps="$4" -o train.data.task_weights.CA="$5" -o train.eval_every=250 \
        -o train.checkpoint_every=500 -o train.keep_checkpoints=2 \
        -o results_dir="$WORK/results/$1" -o runs_dir="$WORK/stages/$1"
    STAGE="$last"
}
dagger() {  # dagger DRIVER SEED1 SEED2: 12 min per box world, the expert labelling
    local world seed
    for world in env1_boxes:$2 env2_boxes:$3; do
        seed=${world#*:}; world=${world%:*}
        collect "$S/bags/dagger_${world}_s$seed" --world "tools/reference_worlds/$world.yaml" \
            --minutes 12 --seed "$seed" -o driver="$1" -o expert.perturb_rate_hz=0 \
            -o expert.steering_noise_std=0 -o expert.throttle_noise_std=0
    done
}
B="$S/bags"
CA_BAGS="$B/env1_s1 $B/env2_s2 $B/env1b_s3 $B/env2b_s4 $B/env1b_s5 $B/env2b_s6"
CA_BAGS="$CA_BAGS $B/env1b_s10 $B/env2b_s8"
stage stage1 "$S/ds" "$WORK/run2/checkpoints/last.pt" 2500 2
stage stage2 "$S/ds_ca" "$STAGE" 1500 3
dagger "$STAGE" 21 22
D1="$B/dagger_env1_boxes_s21 $B/dagger_env2_boxes_s22"
# shellcheck disable=SC2086  # the bag lists are meant to split into words
[ -f "$S/ds_dagger/manifest.json" ] || $BIN/monet-ros build-dataset $CA_BAGS $D1 \
    --out "$S/ds_dagger" --hash stat --quiet
stage stage3 "$S/ds_dagger" "$STAGE" 1500 3
dagger "$STAGE" 23 24
D2="$B/dagger_env1_boxes_s23 $B/dagger_env2_boxes_s24"
# shellcheck disable=SC2086
[ -f "$S/ds_dagger2/manifest.json" ] || $BIN/monet-ros build-dataset $CA_BAGS $D1 $D2 \
    --out "$S/ds_dagger2" --hash stat --quiet
stage stage4 "$S/ds_dagger2" "$STAGE" 1500 3

# 4. Ship the last stage without optimizer state, and its ONNX export. (Moving h_d's mean once
#    more, tools/probe_latent_mean.py --write, would lift the held-out score from 1.314 to 1.319
#    but bring LT and RT closer: row gap 0.058 -> 0.036. So the stage ships as it trained.)
$BIN/python - "$STAGE" "$REF/monet_ref.pt" <<'PY'
import sys
from monet_ros.model.checkpoint import load_checkpoint, save_checkpoint, strip_training_state
save_checkpoint(strip_training_state(load_checkpoint(sys.argv[1])), sys.argv[2])
PY
$BIN/monet-ros export-onnx "$REF/monet_ref.pt" --out "$REF/monet_ref.onnx"

# 5. Decoder: latent decisions of 10,000 validation frames (evenly spread) with their labels.
$BIN/monet-ros extract-features "$REF/monet_ref.pt" --data "$S/ds_dagger2" --split val \
    --limit 10000 --out "$WORK/val_features.npz" --threads 2
$BIN/monet-ros fit-decoder --features "$WORK/val_features.npz" --checkpoint "$REF/monet_ref.pt" \
    --out "$REF/decoder.json" --seed 0
cp "$WORK/stages/stage4/monet-0/metrics.csv" "$REF/metrics.csv"
cp "$WORK/stages/stage4/monet-0/config.yaml" "$REF/train_config.yaml"
(cd "$REF" && sha256sum monet_ref.pt monet_ref.onnx decoder.json > SHA256SUMS)
cat "$REF/SHA256SUMS"
