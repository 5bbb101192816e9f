# The reference model's recipe search (issue 10): fine-tune the shipped MoNet (3500 steps of the
# paper's loss, h_d score 1.000) with the study's LGC recipe and the collision-avoidance data,
# then judge it exactly as the study judges its runs (held-out frames, 35 held-out scenarios).
#   monet-ros study run --config study/reference/reference.yaml [-o train.loss.lambda_lgc=0.2
#       -o results_dir=study/reference/lambda0.2 -o runs_dir=data/study/reference_runs/l0.2]
name: reference-finetune
data: data/study/ds
heldout_data: data/study/ds_heldout
runs_dir: data/study/reference_runs/lambda1
results_dir: study/reference/lambda1
models: [monet]
seeds: [0]
threads: 1
train:
  init_checkpoint: monet_ros/reference/monet_ref.pt
  batch_size: 32
  max_steps: 800
  eval_every: 100
  checkpoint_every: 100
  keep_checkpoints: 1
  val_batch_size: 64
  max_val_batches: 16
  precision: auto      # bf16 where the CPU has native bf16, else fp32 (TrainConfig)
  optim: {lr: 1.0e-4}
  schedule: {kind: cosine, warmup_steps: 50, final_factor: 0.1}
  loss: {lambda_lgc: 1.0, pair_features: centred}
  data: {balance_tasks: true}
