#!/usr/bin/env bash
# Rebuild the shipped reference model and decoder (monet_ros/reference/) with the project's own
# pipeline, in stages that each fit in one 3-hour session on a 2-core CPU and resume from what
# is done (monet_ros/reference/README.md, "Lineage", has the recipe and what each stage makes).
#
# Usage: tools/build_reference.sh [-m MODEL] [-s SEED] [WORK_DIR] [STAGE ...]
#   MODEL     the model variant (default monet; any of the study's, e.g. vitnet): the same recipe,
#             data and budget, so the study's MoNet and ViTNet rows come from the shipped recipe
#   SEED      the training seed (default 0, the shipped model's); the recordings that no trained
#             model drives are shared by every model and seed, the rest lives under
#             WORK_DIR/seed<SEED>/ (monet) or WORK_DIR/<MODEL>-seed<SEED>/
#   WORK_DIR  default data/reference_build (bags and shards: about 45 GB at the peak, since each
#             stage's shards are removed once the stage is done and no later one reads them)
#   STAGE     data base stage1 stage2 dagger1 stage3 dagger2 stage4 dagger3 stage5 ship judge,
#             or all (the default): each named stage runs its unfinished steps; a finished
#             stage is skipped. `install` (never part of all) copies what `ship` made into
#             monet_ros/reference/, for monet seed 0 only, once `judge` promoted it (FORCE=1
#             installs a refused one). The study's ViTNet rows name data to stage5: they read
#             stage5's results, and ship and judge make and gate a car's files, which is MoNet's
#
# Every stage that ends writes <that folder>/done/<stage>.json: the wall time, the SHA-256
# of the checkpoint it trained (or of the data it made) and of the one it started from, so the
# lineage from recordings to the shipped files can be read back. Each training stage also keeps
# its weights (no optimizer state), done file and results in the committed folder KEEP_DIR
# (default study/reference/rebuild-seed<SEED>, or rebuild-<MODEL>-seed<SEED>), and a run whose
# work folder is new goes on after the last kept stage (tools/keep_stage.py); commit KEEP_DIR
# as stages finish. `ship` writes the candidate
# files into <that folder>/reference/ (the checkpoint records the SHA-256 of the training
# checkpoint it was stripped from); `judge` gates them once on the held-out worlds against the
# shipped model (`monet-ros promote`, heldout and heldout2, evaluation seeds 0 and 1, the
# car's camera noise); only
# `install`, named by hand, changes the repository's monet_ros/reference/.
#
# Wall time here (AMD EPYC, 2 cores): data 40 min, base 1 h, stage1 45 min, stage2 30 min, each
# DAgger round 20 min, stage3 and stage4 30 min each, the box-spawn DAgger round 10 min,
# stage5 15 min (fp32), ship 10 min: about 5.5 hours.
#
# In the background beside other work: THREADS=1 and `nice -n 19`. Started with setsid (a
# session of its own), Linux's autogroup scheduling gives it a CPU share of its own that nice
# does not reach (here it kept a whole core from the foreground): lower its group too, with
# `echo 19 > /proc/self/autogroup` in the shell that starts it.
set -euo pipefail
cd "$(dirname "$0")/.."
SEED=0
MODEL=monet
while [ "${1:-}" = -s ] || [ "${1:-}" = -m ]; do
    if [ "$1" = -s ]; then SEED=$2; else MODEL=$2; fi
    shift 2
done
WORK=${1:-data/reference_build}
[ $# -gt 0 ] && shift
STAGES=("$@")
[ ${#STAGES[@]} -eq 0 ] && STAGES=(all)
BIN=.venv/bin
REF=${REFERENCE_DIR:-monet_ros/reference}   # where `install` copies to (a test names another)
# The fine-tunes ran in bf16 autocast on a CPU with native bf16 (AVX-512 BF16 / AMX). Where the
# CPU has none, torch's bf16 convolutions are emulated: 52x slower than fp32 on this 2-core AMD
# EPYC (AVX2; a 2x1x128x128 two-layer conv, 2.34 s against 0.045 s), so the stages train in fp32
# there. PRECISION=bf16|fp32 overrides; every stage's done file records what it used.
if [ -z "${PRECISION:-}" ]; then
    PRECISION=fp32
    grep -qwE 'avx512_bf16|amx_bf16' /proc/cpuinfo 2>/dev/null && PRECISION=bf16
fi
# The expert's side rule in every recording (docs/model.md "The side a box is passed on"):
# PASS_LEFT_WITHIN_M=0.25 passes a box up to 0.25 m left of the centre line on the left. 0 (the
# default) is the rule the shipped model learnt. A work folder's recordings hold one rule
# (WORK_DIR/expert_side says which), and a recipe with another rule keeps its stages apart.
SIDE=${PASS_LEFT_WITHIN_M:-0}
EXPERT=(-o "expert.pass_left_within_m=$SIDE")
TAG=
[ "$SIDE" = 0 ] || TAG=left$SIDE-
KEEP=${KEEP_DIR:-study/reference/rebuild-${TAG}seed$SEED}
[ "$MODEL" = monet ] || KEEP=${KEEP_DIR:-study/reference/rebuild-${TAG}$MODEL-seed$SEED}
B="$WORK/bags"           # recordings no model drives: shared by all seeds
W="$WORK/seed$SEED"      # what this model and seed train, drive and ship
[ "$MODEL" = monet ] || W="$WORK/$MODEL-seed$SEED"
if [ -f "$WORK/expert_side" ] && [ "$(cat "$WORK/expert_side")" != "$SIDE" ]; then
    echo "build_reference: $WORK was recorded with PASS_LEFT_WITHIN_M=$(cat "$WORK/expert_side")," \
        "not $SIDE: use another work folder" >&2
    exit 2
fi
mkdir -p "$B" "$W/done"
echo "$SIDE" > "$WORK/expert_side"
# Training threads (THREADS=1 when the machine is shared: two threads on two busy cores stall).
THREADS=${THREADS:-2}
LAST_STAGE=${LAST_STAGE:-stage5}

log() { echo "[build_reference $MODEL seed $SEED $(date +%H:%M:%S)] $*"; }
sha() { sha256sum "$1" | cut -d' ' -f1; }
done_file() { echo "$W/done/$1.json"; }
is_done() { [ -f "$(done_file "$1")" ]; }
mark_done() {  # mark_done STAGE START_EPOCH PRODUCT_PATH [FROM_PATH]
    local from=null product
    product=$(sha "$3")
    [ -n "${4:-}" ] && from="\"$(sha "$4")\""
    printf '{"stage": "%s", "model": "%s", "seed": %s, "precision": "%s", "wall_s": %s,\n "finished": "%s",\n "product": "%s",\n "product_sha256": "%s",\n "from_sha256": %s,\n "pass_left_within_m": %s}\n' \
        "$1" "$MODEL" "$SEED" "${STAGE_PRECISION:-$PRECISION}" "$(( $(date +%s) - $2 ))" \
        "$(date -u +%FT%TZ)" "$3" \
        "$product" "$from" "${SIDE:-0}" \
        > "$(done_file "$1")"
    log "$1 done: $3 sha256 $product"
}
wants() {  # wants STAGE: was it named (or all)?
    local s
    for s in "${STAGES[@]}"; do [ "$s" = all ] || [ "$s" = "$1" ] && return 0; done
    return 1
}
collect() {  # collect OUT ARGS...: record once
    local out=$1; shift
    [ -f "$out/metadata.yaml" ] || $BIN/monet-ros collect --out "$out" --quiet "${EXPERT[@]}" \
        "$@"
}
dataset() {  # dataset OUT BAG...: shards once
    local out=$1; shift
    [ -f "$out/manifest.json" ] || $BIN/monet-ros build-dataset "$@" --out "$out" --hash stat \
        --quiet
}
trained_to() {  # trained_to CKPT STEP: does CKPT exist and hold at least STEP steps?
    [ -f "$1" ] && $BIN/python -c 'import sys, torch
sys.exit(0 if int(torch.load(sys.argv[1], map_location="cpu", weights_only=False)["step"]) >= int(sys.argv[2]) else 1)' "$1" "$2"
}
resume_from() {  # resume_from CKPT: "--resume CKPT" when an interrupted run left it
    [ -f "$1" ] && echo "--resume $1" || true
}
keep() {  # keep STAGE [SRC[:NAME] ...]: STAGE's weights, done file and SRCs into $KEEP
    # (after mark_done; a stage that cannot be kept is not done: the next run keeps it then)
    local stage=$1 spec copies=()
    shift
    for spec in "$@"; do copies+=(--copy "$spec"); done
    $BIN/python tools/keep_stage.py keep "$stage" --keep "$KEEP" --done "$W/done" \
        "${copies[@]}" || { rm -f "$(done_file "$stage")"
                            echo "build_reference: $stage could not be kept in $KEEP" >&2
                            exit 2; }
}
need() {  # need STAGE: a later stage cannot start before an earlier one is done
    is_done "$1" || { echo "build_reference: stage $1 is not done yet (run it first)" >&2
                      exit 2; }
}

# data: 20 min of expert driving in each training world, 12 min in each box world (seeds 3
# and 4), and 12 min more in each with three times the perturbations (seeds 5, 6, 10, 8: the
# expert labels the way back), 112 min in all (never a held-out or validation world: collect
# refuses those); and 8 min of expert driving in `heldout`, whose frames only the h_d analysis
# reads (ds_heldout, every frame in its train split, no run trains on it).
if wants data && ! is_done data; then
    t0=$(date +%s)
    log "data: recording"
    RW=tools/reference_worlds
    collect "$B/env1_s1" --world env1 --minutes 20 --seed 1
    collect "$B/env2_s2" --world env2 --minutes 20 --seed 2
    collect "$B/env1b_s3" --world $RW/env1_boxes.yaml --minutes 12 --seed 3
    collect "$B/env2b_s4" --world $RW/env2_boxes.yaml --minutes 12 --seed 4
    for ws in env1:5 env2:6 env1:10 env2:8; do
        collect "$B/${ws%:*}b_s${ws#*:}" --world "$RW/${ws%:*}_boxes.yaml" --minutes 12 \
            --seed "${ws#*:}" -o expert.perturb_rate_hz=0.15
    done
    collect "$B/heldout_s9" --world heldout --minutes 8 --seed 9
    dataset "$WORK/ds_heldout" "$B/heldout_s9" --val-fraction 0
    mark_done data "$t0" "$WORK/ds_heldout/manifest.json"
    mkdir -p "$KEEP" && cp "$(done_file data)" "$KEEP/done_data.json"
fi
# A new work folder goes on after the stages kept in $KEEP (their recordings are made again).
if wants base || wants stage1 || wants stage2 || wants stage3 || wants stage4 || wants stage5 \
        || wants ship; then
    $BIN/python tools/keep_stage.py restore --keep "$KEEP" --done "$W/done" \
        base stage1 stage2 stage3 stage4 stage5
fi
BASE_BAGS="$B/env1_s1 $B/env2_s2"
BOX_BAGS="$BASE_BAGS $B/env1b_s3 $B/env2b_s4"
STUDY_BAGS="$BOX_BAGS $B/env1b_s5 $B/env2b_s6"
CA_BAGS="$STUDY_BAGS $B/env1b_s10 $B/env2b_s8"

# base: MoNet, paper architecture, on a short CPU schedule instead of 650k steps at batch 512:
# 2000 steps of a 3000-step cosine schedule on the two expert drives; then (the first model
# drove every turn but hit every box, CA 0/7 on heldout) 1500 more steps, the schedule
# stretched to 3500, with the two box drives added.
if wants base && ! is_done base; then
    need data
    t0=$(date +%s)
    # shellcheck disable=SC2086  # the bag lists are meant to split into words
    dataset "$W/ds_base" $BASE_BAGS
    # An interrupted run resumes exactly from its newest checkpoint (checkpoint_every 250).
    if ! trained_to "$W/base/checkpoints/last.pt" 2000; then
        $BIN/monet-ros train \
        --config config/train.yaml --data "$W/ds_base" --out "$W/base" --quiet \
        -o batch_size=32 -o max_steps=3000 -o stop_step=2000 -o eval_every=250 \
        -o checkpoint_every=250 -o val_batch_size=64 -o max_val_batches=24 \
        -o schedule.kind=cosine -o schedule.warmup_steps=100 -o schedule.final_factor=0.1 \
        -o threads="$THREADS" -o seed="$SEED" -o model.variant="$MODEL" \
        $(resume_from "$W/base/checkpoints/last.pt")
    fi
    # shellcheck disable=SC2086
    dataset "$W/ds_box" $BOX_BAGS
    if ! trained_to "$W/base2/checkpoints/last.pt" 3500; then
        if [ -f "$W/base2/checkpoints/last.pt" ]; then
            from="$W/base2/checkpoints/last.pt"
        else
            mkdir -p "$W/base2" && cp "$W/base/metrics.csv" "$W/base2/"
            from="$W/base/checkpoints/step_00002000.pt"
        fi
        $BIN/monet-ros train --data "$W/ds_box" --out "$W/base2" --quiet \
            --resume "$from" -o max_steps=3500 -o stop_step=0 -o threads="$THREADS"
    fi
    # base trains as config/train.yaml says (fp32), whatever PRECISION the fine-tunes use
    STAGE_PRECISION=fp32 mark_done base "$t0" "$W/base2/checkpoints/last.pt"
    keep base "$W/base/metrics.csv:base_metrics.csv" "$W/base/config.yaml:base_config.yaml" \
        "$W/base2/metrics.csv:base2_metrics.csv" "$W/base2/config.yaml:base2_config.yaml"
    rm -rf "$W/ds_base" "$W/ds_box"
fi

# Fine-tunes (issue 10; study/NOTES.md, "The reference recipe search"), each judged as the study
# judges its runs (results under $W/results/<stage>/). Every stage first moves h_d's mean over
# 2000 training frames into control's bias (init_centre_latent: no action changes), then trains
# with LGC at 0.25 on all pairs labelled on batch-centred z_p and the tasks balanced, CA drawn
# more often.
ft_stage() {  # ft_stage NAME FROM[+AFTER] DATA STEPS CA_WEIGHT BAGS...: start from stage
    # FROM's checkpoint, once stage AFTER (the DAgger round whose recordings are among BAGS)
    # is done too. A DAgger round's product is its recording, never a checkpoint to start from.
    local name=$1 prev=${2%%+*} after=${2#*+} data=$3 steps=$4 ca=$5 from last t0 centre
    shift 5
    wants "$name" && ! is_done "$name" || return 0
    need "$prev"
    [ "$after" = "$prev" ] || need "$after"
    t0=$(date +%s)
    from=$(sed -n 's/.*"product": "\(.*\)",/\1/p' "$(done_file "$prev")")
    case $from in
        *.pt) ;;
        *) echo "build_reference: $name would start from $from, not a checkpoint" >&2; exit 2 ;;
    esac
    dataset "$data" "$@"
    # ViTNet has no h_d to centre (its trainer refuses init_centre_latent; ViTNet's stage 1
    # stopped there on 2026-12-24), and trains without LGC whatever the weight.
    centre=2000
    [ "$MODEL" = vitnet ] && centre=0
    last="$W/stages/$name/$MODEL-$SEED/checkpoints/last.pt"
    # A checkpoint at every evaluation: a session that ends mid-stage loses at most 250 steps
    # (with 500, seed 1's stage 3 lost its first 250 and began again).
    [ -f "$W/results/$name/$MODEL-$SEED/result.json" ] || $BIN/monet-ros study run \
        --config study/reference/reference.yaml -o "seeds=[$SEED]" -o "models=[$MODEL]" \
        -o data="$data" -o heldout_data="$WORK/ds_heldout" -o train.init_checkpoint="$from" \
        -o train.init_centre_latent="$centre" -o train.loss.lambda_lgc=0.25 \
        -o train.loss.pairing=all -o train.loss.pair_features=centred \
        -o train.max_steps="$steps" -o train.data.task_weights.CA="$ca" \
        -o train.precision="$PRECISION" \
        -o train.eval_every=250 -o train.checkpoint_every=250 -o train.keep_checkpoints=2 \
        -o results_dir="$W/results/$name" -o runs_dir="$W/stages/$name"
    mark_done "$name" "$t0" "$last" "$from"
    keep "$name" "$W/results/$name/$MODEL-$SEED:$name"
    rm -rf "$data"
}
dagger() {  # dagger NAME STAGE SEED1 SEED2 [MINUTES [COLLECT_ARGS...]]: the stage drives
    # MINUTES (12) per box world, the expert labels every frame
    local name=$1 driver t0 world seed minutes=${5:-12} extra=("${@:6}")
    wants "$name" && ! is_done "$name" || return 0
    need "$2"
    t0=$(date +%s)
    driver=$(sed -n 's/.*"product": "\(.*\)",/\1/p' "$(done_file "$2")")
    # The stage drives as its fp32 ONNX export (checked against torch when made, and recording
    # the checkpoint's SHA-256): a minute of DAgger driving took 12.8 s against 26.4 s with the
    # checkpoint in eager torch here.
    mkdir -p "$W/drivers"
    if [ ! -f "$W/drivers/$2.onnx" ]; then   # written whole or not at all
        $BIN/monet-ros export-onnx "$driver" --out "$W/drivers/partial-$2.onnx"
        mv "$W/drivers/partial-$2.onnx" "$W/drivers/$2.onnx"
    fi
    for world in env1_boxes:$3 env2_boxes:$4; do
        seed=${world#*:}; world=${world%:*}
        collect "$W/bags/dagger_${world}_s$seed" --world "tools/reference_worlds/$world.yaml" \
            --minutes "$minutes" --seed "$seed" -o driver="$W/drivers/$2.onnx" \
            -o expert.perturb_rate_hz=0 \
            -o expert.steering_noise_std=0 -o expert.throttle_noise_std=0 "${extra[@]}"
    done
    mark_done "$name" "$t0" "$W/bags/dagger_${world}_s$seed/metadata.yaml" "$driver"
    cp "$(done_file "$name")" "$KEEP/done_$name.json"   # the record; recordings stay outside
}
# Stage 1: 2,500 steps, CA 2x, the study's data; stage 2: 1,500 steps, CA 3x, two more
# perturbed box drives; stages 3 and 4: 1,500 steps, CA 3x, with DAgger drives of the stage
# before (docs/model.md, "DAgger recordings").
D1="$W/bags/dagger_env1_boxes_s21 $W/bags/dagger_env2_boxes_s22"
D2="$W/bags/dagger_env1_boxes_s23 $W/bags/dagger_env2_boxes_s24"
# Stage 5 (issue 22; study/levers/README.md): stage 4 drives 6 min per box world with 70% of
# its spawns 0.8-3 m before a box and a respawn every 10 s (docs/model.md, "Box spawns"), the
# expert labels; 600 steps, CA 3x, on those two drives and 20 min of expert driving. On the
# shipped stage-4 model this took val1's CA from 3/7 to 5/7, every turn kept.
D3="$W/bags/dagger_env1_boxes_s33 $W/bags/dagger_env2_boxes_s34"
# shellcheck disable=SC2086
{
    ft_stage stage1 base "$W/ds_stage1" 2500 2 $STUDY_BAGS
    ft_stage stage2 stage1 "$W/ds_stage2" 1500 3 $CA_BAGS
    dagger dagger1 stage2 21 22
    ft_stage stage3 stage2+dagger1 "$W/ds_stage3" 1500 3 $CA_BAGS $D1
    dagger dagger2 stage3 23 24
    ft_stage stage4 stage3+dagger2 "$W/ds_stage4" 1500 3 $CA_BAGS $D1 $D2
    dagger dagger3 stage4 33 34 6 -o box_spawn_share=0.7 -o respawn_every_s=10
    ft_stage stage5 stage4+dagger3 "$W/ds_stage5" 600 3 $B/env1_s1 $D3
}

# ship: the last stage (stage5; LAST_STAGE=stage4 ships the recipe before issue 22) without
# optimizer state (recording the SHA-256 of the checkpoint it was
# stripped from), its ONNX export, and the decoder fitted on the latent decisions of 10,000
# validation frames (evenly spread), bound to the shipped checkpoint.
if wants ship && ! is_done ship; then
    need "$LAST_STAGE"
    t0=$(date +%s)
    OUT="$W/reference"
    mkdir -p "$OUT"
    LAST=$(sed -n 's/.*"product": "\(.*\)",/\1/p' "$(done_file "$LAST_STAGE")")
    $BIN/python tools/keep_stage.py strip "$LAST" "$OUT/monet_ref.pt"
    $BIN/monet-ros export-onnx "$OUT/monet_ref.pt" --out "$OUT/monet_ref.onnx"
    # The int8 export beside it, so the node's backend auto has both to time (docs/performance.md,
    # "The backend auto picks"); it records the same checkpoint SHA-256.
    $BIN/monet-ros export-onnx "$OUT/monet_ref.onnx" --int8 --calibration sim
    # shellcheck disable=SC2086
    dataset "$W/ds_stage4" $CA_BAGS $D1 $D2
    $BIN/monet-ros extract-features "$OUT/monet_ref.pt" --data "$W/ds_stage4" --split val \
        --limit 10000 --out "$W/val_features.npz" --threads 2
    $BIN/monet-ros fit-decoder --features "$W/val_features.npz" \
        --checkpoint "$OUT/monet_ref.pt" --out "$OUT/decoder.json" --seed 0
    RUN="$W/stages/$LAST_STAGE/$MODEL-$SEED"
    [ -f "$RUN/metrics.csv" ] || RUN="$KEEP/$LAST_STAGE"   # a stage restored from $KEEP
    cp "$RUN/metrics.csv" "$OUT/metrics.csv"
    cp "$RUN/config.yaml" "$OUT/train_config.yaml"
    (cd "$OUT" && sha256sum monet_ref.pt monet_ref.onnx monet_ref.int8.onnx decoder.json \
        > SHA256SUMS)
    cat "$OUT/SHA256SUMS"
    mark_done ship "$t0" "$OUT/monet_ref.pt" "$LAST"
    rm -rf "$W/ds_stage4"
fi

# judge: the candidate against the shipped model, once, on the two held-out worlds no stage
# trained or was tuned on, over two evaluation seeds with the car's camera noise
# (--sensor-noise: without it both seeds drive MoNet the same way; docs/model.md, "Evaluation
# seeds") (monet_ros/study/promote.py; exit 1, a refusal, is a verdict, recorded like a pass).
# The report is $W/judge/promote.json. The first judging of MoNet seeds 0 and 1 (2026-12-24)
# ran without the noise, so one evaluation twice; it is kept as judge-noiseless/.
if wants judge && ! is_done judge; then
    need ship
    t0=$(date +%s)
    rc=0
    # The fp32 ONNX exports (matching torch to 1e-6; the car runs an export): heldout's LT
    # scenarios took 18.7 s to drive against the checkpoint's 42.2 s in eager torch here.
    $BIN/monet-ros promote "$W/reference/monet_ref.onnx" --baseline "$REF/monet_ref.onnx" \
        --worlds heldout heldout2 --seeds 0 1 --sensor-noise --threads "$THREADS" \
        --out "$W/judge" \
        --quiet || rc=$?
    [ "$rc" -le 1 ] || { echo "build_reference: judge failed (exit $rc)" >&2; exit "$rc"; }
    mark_done judge "$t0" "$W/judge/promote.json" "$W/reference/monet_ref.onnx"
fi

# install (named by hand, never by all): the judged files into the repository's
# monet_ros/reference/, with their SHA256SUMS, metrics and training config; monet seed 0 only.
for s in "${STAGES[@]}"; do [ "$s" = install ] || continue
    [ "$MODEL/$SEED" = monet/0 ] || { echo "build_reference: only monet seed 0 installs" >&2
                                      exit 2; }
    need judge
    if ! $BIN/python -c 'import json, sys
sys.exit(0 if json.load(open(sys.argv[1]))["verdict"] == "promoted" else 1)' \
            "$W/judge/promote.json" && [ "${FORCE:-0}" != 1 ]; then
        echo "build_reference: the judge refused $W/reference/monet_ref.onnx" \
             "($W/judge/promote.json); FORCE=1 installs it anyway" >&2
        exit 1
    fi
    (cd "$W/reference" && sha256sum -c --quiet SHA256SUMS)
    cp "$W/reference"/{monet_ref.pt,monet_ref.onnx,monet_ref.int8.onnx,decoder.json} \
       "$W/reference"/{metrics.csv,train_config.yaml,SHA256SUMS} "$REF/"
    log "installed $W/reference into $REF"
done
