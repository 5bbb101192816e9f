#!/usr/bin/env bash
# The spawn levers of 2026-12-25 (issue 22; study/levers/README.md), each a DAgger round and a
# 600-step fine-tune from the recipe's stage 5, judged on val1 with camera noise.
#
#   study/levers/spawn_levers.sh LEVER SEED WORK BUILD
#     LEVER  far:  stage 5 drives with 70% of its spawns 0.8-8 m before a box (dagger3: 0.8-3 m),
#                  fine-tuned on that and env1_s1
#            mix:  far's recordings beside dagger3's made again (stage 4 driving, seeds 33/34)
#            turn: stage 5 drives with half of its spawns 2-5 m before a junction onto a box's
#                  corridor (box_turn_share 0.5; of the rest 60% box spawns 0.8-3 m), beside
#                  dagger3's made again
#            long: mix's recordings, 1500 steps instead of 600 (run with `mix` done: its shards)
#     SEED   the recipe's training seed (its stage5.pt in study/reference/rebuild-seedSEED/)
#     WORK   a folder outside the repository for recordings, shards, runs and results
#     BUILD  tools/build_reference.sh's work folder: its bags/env1_s1, ds_heldout and
#            seedSEED/drivers/stage4.onnx
# Run from the repository root; each step is skipped when its product exists (a rerun resumes).
# `far` runs before `mix` and `turn` need its stage-5 driver, and `mix` before `turn` and
# `long` need its dagger3 (and `long` its shards).
set -euo pipefail
LEVER=$1 S=$2 WORK=$3 BUILD=$4
BIN=.venv/bin
F=$WORK/seed$S          # far (and the stage-5 driver)
X=$WORK/mix-seed$S      # mix (and dagger3 made again)
T=$WORK/turn-seed$S
B=$BUILD/bags
FROM=study/reference/rebuild-seed$S/stage5.pt
log() { echo "[spawn lever $LEVER seed $S $(date +%H:%M:%S)] $*"; }
# shellcheck source=study/levers/lever_steps.sh
. study/levers/lever_steps.sh
case $LEVER in
    far) M=$F ;;
    mix) M=$X ;;
    turn) M=$T ;;
    long) M=$WORK/long-seed$S ;;
    *) echo "spawn_levers: LEVER is far, mix, turn or long, not $LEVER" >&2; exit 2 ;;
esac
STEPS=600
[ "$LEVER" = long ] && STEPS=1500
mkdir -p "$M"
export_once "$FROM" "$F/stage5.onnx"
# env1_boxes seed 48 and env2_boxes seed 46: the first seeds from 45 whose boxes all fit.
FAR="$F/bags/d4_env1_boxes_s48 $F/bags/d4_env2_boxes_s46"
D3="$X/bags/d3_env1_boxes_s33 $X/bags/d3_env2_boxes_s34"
TURN="$T/bags/d5_env1_boxes_s48 $T/bags/d5_env2_boxes_s46"
if [ "$LEVER" = far ]; then
    for ws in env1_boxes:48 env2_boxes:46; do
        dagger "$F/bags/d4_${ws%:*}_s${ws#*:}" "$F/stage5.onnx" "${ws%:*}" "${ws#*:}" \
            -o box_spawn_share=0.7 -o box_spawn_min_m=0.8 -o box_spawn_max_m=8 \
            -o respawn_every_s=12
    done
    BAGS="$B/env1_s1 $FAR"
else
    for ws in env1_boxes:33 env2_boxes:34; do
        dagger "$X/bags/d3_${ws%:*}_s${ws#*:}" "$BUILD/seed$S/drivers/stage4.onnx" \
            "${ws%:*}" "${ws#*:}" -o box_spawn_share=0.7 -o respawn_every_s=10
    done
    BAGS="$B/env1_s1 $D3 $FAR"
fi
if [ "$LEVER" = turn ]; then
    for ws in env1_boxes:48 env2_boxes:46; do
        dagger "$T/bags/d5_${ws%:*}_s${ws#*:}" "$F/stage5.onnx" "${ws%:*}" "${ws#*:}" \
            -o box_turn_share=0.5 -o box_spawn_share=0.6 -o respawn_every_s=12
    done
    BAGS="$B/env1_s1 $D3 $TURN"
fi
DS=$M/ds
[ "$LEVER" = long ] && DS=$X/ds
# shellcheck disable=SC2086  # the bag lists are meant to split into words
[ -f "$DS/manifest.json" ] || $BIN/monet-ros build-dataset $BAGS --out "$DS" --hash stat \
    --quiet
# Stage 5's step count (long: 1500).
fine_tune "$DS" "$STEPS" "$M"
val1_noise "$M/cand.onnx" "$M/val1_cand_noise"
[ "$LEVER" = far ] && val1_noise "$F/stage5.onnx" "$M/val1_stage5_noise"
log done
