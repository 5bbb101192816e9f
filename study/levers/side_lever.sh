#!/usr/bin/env bash
# The pass-side levers of 2026-12-25 (issue 22; study/levers/README.md "The side a box is passed
# on"): every recording of a fine-tune made again with one of the expert's side rules, then
# STEPS (600) from the recipe's stage 5 with its fine-tune settings, judged on val1 with camera
# noise, and the side probe of the result.
#
#   study/levers/side_lever.sh RULE SEED WORK BUILD [STEPS]
#     RULE   left025: a box up to 0.25 m left of the centre line passed on the left
#                     (expert.pass_left_within_m=0.25)
#            car:     the side chosen at every step from where the car is heading
#                     (expert.pass_side_from_car=true)
#     SEED   the recipe's training seed (its stage5.pt in study/reference/rebuild-seedSEED/)
#     WORK   a folder outside the repository for recordings, shards, runs and results
#     BUILD  tools/build_reference.sh's work folder: its seedSEED/drivers/stage4.onnx and
#            ds_heldout
#     STEPS  the fine-tune's steps; other than 600 it trains the 600-step run's shards
#            again, into WORK/RULE-seedSEED/stepsSTEPS/
# The recordings: env1_s1 (the recipe's base drive, 20 min, the expert driving) made again with
# the rule and shared by both seeds; dagger3's two rounds made again (stage 4 driving,
# env1_boxes seed 33, env2_boxes seed 34, 70% box spawns 0.8-3 m); and a round with stage 5
# driving (env1_boxes 48, env2_boxes 46: 30% turn spawns, of the rest 60% box spawns 0.8-6 m).
# Each step is skipped when its product exists (a rerun resumes).
set -euo pipefail
RULE=$1 S=$2 WORK=$3 BUILD=$4 STEPS=${5:-600}
BIN=.venv/bin
M=$WORK/$RULE-seed$S
R=$M                     # where this run's results go
[ "$STEPS" = 600 ] || R=$M/steps$STEPS
FROM=study/reference/rebuild-seed$S/stage5.pt
case $RULE in
    left025) SIDE=(-o expert.pass_left_within_m=0.25) ;;
    car) SIDE=(-o expert.pass_side_from_car=true) ;;
    *) echo "side_lever: RULE is left025 or car, not $RULE" >&2; exit 2 ;;
esac
log() { echo "[side lever $RULE seed $S $(date +%H:%M:%S)] $*"; }
# shellcheck source=study/levers/lever_steps.sh
. study/levers/lever_steps.sh
export_once "$FROM" "$M/stage5.onnx"
for ws in env1_boxes:33 env2_boxes:34; do
    dagger "$M/bags/d3_${ws%:*}_s${ws#*:}" "$BUILD/seed$S/drivers/stage4.onnx" "${ws%:*}" \
        "${ws#*:}" "${SIDE[@]}" -o box_spawn_share=0.7 -o respawn_every_s=10
done
for ws in env1_boxes:48 env2_boxes:46; do
    dagger "$M/bags/d6_${ws%:*}_s${ws#*:}" "$M/stage5.onnx" "${ws%:*}" "${ws#*:}" "${SIDE[@]}" \
        -o box_turn_share=0.3 -o box_spawn_share=0.6 -o box_spawn_max_m=6 -o respawn_every_s=12
done
E=$WORK/env1_s1_$RULE
(   # one copy of the base drive for both seeds: the first lane records it, the other waits
    flock 9
    [ -f "$E/metadata.yaml" ] || { log "collect $E"; $BIN/monet-ros collect --out "$E" --quiet \
        --world env1 --minutes 20 --seed 1 "${SIDE[@]}"; }
) 9>"$WORK/env1_s1_$RULE.lock"
BAGS="$E $M/bags/d3_env1_boxes_s33 $M/bags/d3_env2_boxes_s34 $M/bags/d6_env1_boxes_s48 \
$M/bags/d6_env2_boxes_s46"
# shellcheck disable=SC2086  # the bag list is meant to split into words
[ -f "$M/ds/manifest.json" ] || $BIN/monet-ros build-dataset $BAGS --out "$M/ds" --hash stat \
    --quiet
fine_tune "$M/ds" "$STEPS" "$R"
val1_noise "$R/cand.onnx" "$R/val1_cand_noise"
[ -f "$R/probe.json" ] || $BIN/python study/levers/side_probe.py --policy "$R/cand.onnx" \
    --out "$R/probe.json"
log done
