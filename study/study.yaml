# StudyConfig (monet_ros/study/config.py): the five models of paper section 4.2 on the same
# data, budget and seeds. `monet-ros study run` trains and judges every unfinished run;
# `monet-ros study report` rebuilds study/REPORT.md from study/results/.
# Data: tools/build_study_data.sh (expert drives in env1/env2, box worlds, perturbed drives;
# held-out frames from the heldout world, which no run trains on).
name: cpu-study-v1
data: data/study/ds
heldout_data: data/study/ds_heldout
runs_dir: data/study/runs
results_dir: study/results
models: [monet, vitnet, monet_mul, monet_iden, monet_nolgc]
seeds: [0, 1]
features_limit: 3000
decoder_limit: 3000
tsne_points: 1500
world: heldout
eval_seed: 0
threads: 1
# Shared TrainConfig overrides. The budget fits a 2-core CPU: 1000 steps at batch 32 is 32k
# samples, 1e-4 of the paper's 650k steps at batch 512.
train:
  batch_size: 32
  max_steps: 1000
  eval_every: 100
  checkpoint_every: 100
  keep_checkpoints: 1
  val_batch_size: 64
  max_val_batches: 16
  precision: auto      # bf16 where the CPU has native bf16, else fp32 (TrainConfig)
  schedule: {kind: cosine, warmup_steps: 100, final_factor: 0.1}
  # The LGC recipe (docs/model.md): pairs chosen on batch-centred z_p, and a weight that
  # makes LGC felt at this budget. vitnet and monet_nolgc train without LGC whatever the
  # weight.
  loss: {lambda_lgc: 1.0, pair_features: centred}
