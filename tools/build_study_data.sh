#!/usr/bin/env bash
# Build the study's data (study/study.yaml): expert drives in the two training worlds, the
# box worlds for collision avoidance, perturbed drives (the expert labels the way back), and
# frames of the held-out world for the task-specificity analysis (no run trains on them).
# About 20 min on a 2-core CPU and 30 GB of bags. Usage: tools/build_study_data.sh [WORK_DIR]
# (default data/study; finished steps are kept, so it can be rerun after an interruption).
# CA_EXTRA=1 tools/build_study_data.sh also builds ds_ca (see the end of this script).
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-data/study}
BIN=.venv/bin
mkdir -p "$WORK/bags"
collect() {
    local out=$1; shift
    [ -f "$WORK/bags/$out/metadata.yaml" ] || \
        $BIN/monet-ros collect --out "$WORK/bags/$out" --quiet "$@"
}
collect env1_s1 --world env1 --minutes 20 --seed 1
collect env2_s2 --world env2 --minutes 20 --seed 2
collect env1b_s3 --world tools/reference_worlds/env1_boxes.yaml --minutes 12 --seed 3
collect env2b_s4 --world tools/reference_worlds/env2_boxes.yaml --minutes 12 --seed 4
# Three times the perturbations of a normal drive: more recoveries for the network to learn.
collect env1b_s5 --world tools/reference_worlds/env1_boxes.yaml --minutes 12 --seed 5 \
    -o expert.perturb_rate_hz=0.15
collect env2b_s6 --world tools/reference_worlds/env2_boxes.yaml --minutes 12 --seed 6 \
    -o expert.perturb_rate_hz=0.15
collect heldout_s9 --world heldout --minutes 8 --seed 9
B="$WORK/bags"
[ -f "$WORK/ds/manifest.json" ] || $BIN/monet-ros build-dataset "$B/env1_s1" "$B/env2_s2" \
    "$B/env1b_s3" "$B/env2b_s4" "$B/env1b_s5" "$B/env2b_s6" --out "$WORK/ds" --hash stat --quiet
# Every held-out frame in the train split: nothing trains on it, the analysis reads it whole.
[ -f "$WORK/ds_heldout/manifest.json" ] || $BIN/monet-ros build-dataset "$B/heldout_s9" \
    --out "$WORK/ds_heldout" --val-fraction 0 --hash stat --quiet
# With CA_EXTRA=1: two more perturbed box recordings (new box layouts, seeds 10 and 8) and
# ds_ca, all eight training recordings together: the data of the reference search's stage 2
# (study/NOTES.md, "The reference recipe search"). About 15 more minutes and 10 GB.
if [ "${CA_EXTRA:-0}" = 1 ]; then
    collect env1b_s10 --world tools/reference_worlds/env1_boxes.yaml --minutes 12 --seed 10 \
        -o expert.perturb_rate_hz=0.15
    collect env2b_s8 --world tools/reference_worlds/env2_boxes.yaml --minutes 12 --seed 8 \
        -o expert.perturb_rate_hz=0.15
    [ -f "$WORK/ds_ca/manifest.json" ] || $BIN/monet-ros build-dataset "$B/env1_s1" \
        "$B/env2_s2" "$B/env1b_s3" "$B/env2b_s4" "$B/env1b_s5" "$B/env2b_s6" "$B/env1b_s10" \
        "$B/env2b_s8" --out "$WORK/ds_ca" --hash stat --quiet
fi
echo "study data in $WORK"
