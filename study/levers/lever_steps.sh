# Steps the lever scripts share (spawn_levers.sh, side_lever.sh; study/levers/README.md), sourced
# after they set BIN, S (the training seed), FROM (the stage-5 checkpoint), BUILD
# (tools/build_reference.sh's work folder) and log(). Each step is skipped when its product
# exists, so a rerun resumes.

dagger() {  # dagger OUT DRIVER WORLD SEED ARGS...: 6 min of DAgger, the expert labelling
    local out=$1 driver=$2 world=$3 seed=$4
    shift 4
    [ -f "$out/metadata.yaml" ] || { log "dagger $out"; $BIN/monet-ros collect --out "$out" \
        --quiet --world "tools/reference_worlds/$world.yaml" --minutes 6 --seed "$seed" \
        -o driver="$driver" -o expert.perturb_rate_hz=0 -o expert.steering_noise_std=0 \
        -o expert.throttle_noise_std=0 "$@"; }
}

export_once() {  # export_once CKPT ONNX: the fp32 export, written whole or not at all
    [ -f "$2" ] || { mkdir -p "$(dirname "$2")"; $BIN/monet-ros export-onnx "$1" \
        --out "$2.partial.onnx" && mv "$2.partial.onnx" "$2"; }
}

fine_tune() {  # fine_tune DATA STEPS OUT: the recipe's fine-tune settings (build_reference.sh
    # ft_stage) from FROM for STEPS, results and run under OUT, its export OUT/cand.onnx
    local data=$1 steps=$2 out=$3
    mkdir -p "$out"
    [ -f "$out/results/monet-$S/result.json" ] || $BIN/monet-ros study run \
        --config study/reference/reference.yaml -o "seeds=[$S]" -o "models=[monet]" \
        -o data="$data" -o heldout_data="$BUILD/ds_heldout" -o train.init_checkpoint="$FROM" \
        -o train.init_centre_latent=2000 -o train.loss.lambda_lgc=0.25 \
        -o train.loss.pairing=all -o train.loss.pair_features=centred \
        -o train.max_steps="$steps" -o train.data.task_weights.CA=3 -o train.precision=bf16 \
        -o train.eval_every=250 -o train.checkpoint_every=250 -o train.keep_checkpoints=2 \
        -o results_dir="$out/results" -o runs_dir="$out/runs"
    export_once "$out/runs/monet-$S/checkpoints/last.pt" "$out/cand.onnx"
}

val1_noise() {  # val1_noise POLICY OUT_PREFIX: val1 with camera noise, evaluation seeds 0 and 1
    local e
    for e in 0 1; do
        [ -f "$2_s$e.json" ] || $BIN/monet-ros evaluate --world val1 --policy "$1" --seed "$e" \
            --sensor-noise --quiet --out "$2_s$e.json"
    done
}
