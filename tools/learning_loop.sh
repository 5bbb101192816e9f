#!/usr/bin/env bash
# Issue 25's loop, closed in the simulator (docs/flight_recorder.md, "The loop in the
# simulator"): the shipped model drives the two box worlds it was trained on with a safety driver
# beside it (sim/safety_driver.py: the expert takes the car through the RC override when MoNet
# strays); the flight recorder, run over each drive, keeps only the RC overrides; one fine-tune
# round on those interventions, one of the same size and recipe on frames sampled uniformly
# from the whole drives; `monet-ros promote` judges each on the held-out worlds.
#
#   tools/learning_loop.sh WORK        (resumes: a finished step is not run again)
#
# MINUTES (8) of sim time per world, STEPS (150) per round, THREADS (1) per process, SEEDS
# ("0 1") of the held-out evaluation. Everything goes under WORK; the summary is WORK/loop.json.
set -euo pipefail
cd "$(dirname "$0")/.."
W=${1:?usage: tools/learning_loop.sh WORK}
MINUTES=${MINUTES:-8}
STEPS=${STEPS:-150}
THREADS=${THREADS:-1}
SEEDS=${SEEDS:-0 1}
BIN=.venv/bin
REF=monet_ros/reference/monet_ref.pt
DRIVER=monet_ros/reference/monet_ref.onnx
WORLDS="env1_boxes:53 env2_boxes:55"    # the shipped model's training worlds, new seeds
mkdir -p "$W"
say() { echo "[learning_loop $(date +%H:%M:%S)] $*"; }

# 1. The drives, the safety driver beside MoNet; 2. the flight recorder over each.
for spec in $WORLDS; do
    world=${spec%:*}; seed=${spec#*:}
    if [ ! -f "$W/drives/$world/collect.yaml" ]; then
        say "drive $world seed $seed, $MINUTES min"
        rm -rf "$W/drives/$world"
        $BIN/monet-ros collect --out "$W/drives/$world" --quiet \
            --world "tools/reference_worlds/$world.yaml" --minutes "$MINUTES" --seed "$seed" \
            -o driver="$DRIVER" -o driver_threads="$THREADS" -o safety.enabled=true \
            -o box_spawn_share=0.7 -o respawn_every_s=10 \
            -o expert.perturb_rate_hz=0 -o expert.steering_noise_std=0 \
            -o expert.throttle_noise_std=0
    fi
    if [ ! -f "$W/snapshots/$world/flight_record.json" ]; then
        rm -rf "$W/snapshots/$world"
        $BIN/monet-ros flight-record "$W/drives/$world" "$W/snapshots/$world" \
            --triggers rc_override
    fi
done

# 3. The two data sets: the person's frames of the snapshots; as many frames drawn uniformly
# from the whole drives, labelled with what the car executed.
if [ ! -f "$W/ds_interventions/manifest.json" ]; then
    rm -rf "$W/ds_interventions"
    $BIN/monet-ros build-dataset "$W"/snapshots/* --out "$W/ds_interventions" --quiet \
        --label executed --interventions-only --hash stat
fi
frames=$($BIN/python -c "import json, sys
m = json.load(open(sys.argv[1]))
print(sum(m['splits'][s]['count'] for s in ('train', 'val')))" "$W/ds_interventions/manifest.json")
if [ ! -f "$W/ds_uniform/manifest.json" ]; then
    rm -rf "$W/ds_uniform"
    $BIN/monet-ros build-dataset "$W"/drives/* --out "$W/ds_uniform" --quiet \
        --label executed --sample "$frames" --sample-seed 0 --hash stat
fi

# 4. One round on each, the same recipe (the box-spawn lever's, study/levers/), side by side.
round() {  # round NAME DATA
    [ -f "$W/rounds/$1/checkpoints/last.pt" ] && return 0
    rm -rf "$W/rounds/$1"
    $BIN/monet-ros train --config study/levers/boxspawn_dagger_train_config.yaml --data "$2" \
        --out "$W/rounds/$1" --quiet -o max_steps="$STEPS" -o threads="$THREADS" \
        -o init_checkpoint="$REF" -o eval_every=50 -o checkpoint_every="$STEPS" \
        -o keep_checkpoints=1
}
say "rounds: $frames frames each, $STEPS steps"
round interventions "$W/ds_interventions" &
round uniform "$W/ds_uniform" &
wait

# 5. The gate: each against the shipped model on heldout and heldout2 (exit 1 = refused).
gate() {  # gate NAME
    [ -f "$W/promote/$1/promote.json" ] && return 0
    rm -rf "$W/promote/$1"
    # shellcheck disable=SC2086
    $BIN/monet-ros promote "$W/rounds/$1/checkpoints/last.pt" --out "$W/promote/$1" \
        --seeds $SEEDS --threads "$THREADS" --quiet || [ $? -eq 1 ]
}
gate interventions &
gate uniform &
wait
$BIN/python tools/learning_loop_summary.py "$W" > "$W/loop.json"
say "done: $W/loop.json"
