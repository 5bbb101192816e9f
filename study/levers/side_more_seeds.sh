#!/usr/bin/env bash
# val1's CA scenarios over four more evaluation seeds (2-5) with camera noise, the car-side
# lever at 2,000 steps against stage 5 (study/levers/README.md "The side a box is passed on"):
# how often noise lets each through the head-on box.
#
#   study/levers/side_more_seeds.sh SEED WORK OUT
#     SEED  the training seed; WORK side_lever.sh's work folder (its car-seedSEED/steps2000/
#           cand.onnx and left025-seedSEED/stage5.onnx); OUT where the JSON goes
set -euo pipefail
S=$1 WORK=$2 OUT=$3
mkdir -p "$OUT"
for e in 2 3 4 5; do
    for p in "car:$WORK/car-seed$S/steps2000/cand.onnx" "stage5:$WORK/left025-seed$S/stage5.onnx"
    do
        out="$OUT/val1_CA_${p%%:*}_seed${S}_noise_s$e.json"
        [ -f "$out" ] || .venv/bin/monet-ros evaluate --world val1 --policy "${p#*:}" \
            --tasks CA --seed "$e" --sensor-noise --quiet --out "$out"
    done
done
