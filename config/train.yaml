# TrainConfig (monet_ros/training/config.py): the authors' training set-up (paper appendix).
# Values here equal the dataclass defaults (test/test_trainer.py checks it). Override per run:
#   monet-ros train --config config/train.yaml --data DIR --out runs/x -o optim.lr=1e-4
model:
  # Any ModelConfig field (config/model.yaml lists them all); variant is the section 4.2 switch.
  variant: monet
loss:
  lambda_tau: 0.1      # throttle weight in the imitation loss (Eq. 6)
  lambda_lgc: 5.0e-4   # LGC weight (Eq. 8); monet_nolgc and vitnet train without LGC
  kappa: 0.5           # cosine threshold on z_p for a positive pair (Eq. 7)
  pairing: neighbour   # neighbour (the authors' roll by one) or all
  pair_features: raw   # z_p the pair choice sees: raw (paper), centred or standardised
optim:
  lr: 3.0e-4
  betas: [0.9, 0.999]
  eps: 1.0e-8
  weight_decay: 0.0
  grad_clip: 50.0      # max global gradient norm; <= 0 disables clipping
schedule:
  # LambdaLR multiplier: constant, linear or cosine (to final_factor at max_steps), after an
  # optional linear warmup. The paper names LambdaLR but not its lambda.
  kind: constant
  warmup_steps: 0
  final_factor: 0.0
data:
  source: synthetic    # or a shard directory written by build-dataset (--data overrides)
  synthetic_train_size: 4096
  synthetic_val_size: 1024
  num_workers: 0
  balance_tasks: false # equal draws per task label (simulator labels; sampling only)
  intervention_weight: 1.0 # draw intervention frames (build-dataset --label executed) this often
  augment:
    # Random horizontal shift with steering correction (Bojarski et al. 2016), near-straight
    # samples only. Shift px are of the stored model-input image; the gain is uncalibrated.
    enabled: true
    probability: 0.5
    min_shift_px: 50
    max_shift_px: 100
    steer_per_px: 0.004
    straight_threshold: 0.1
seed: 0
batch_size: 512        # global batch over all ranks
max_steps: 650000
stop_step: 0           # stop early here (0 = max_steps); the lr schedule still spans max_steps
eval_every: 2000
checkpoint_every: 10000
keep_checkpoints: 3
val_batch_size: 512
max_val_batches: 0     # 0 = whole validation split
log_every: 20
quiet: false
threads: 0             # torch threads per process (0 = torch default)
precision: fp32        # fp32, bf16 (CPU autocast of the forward; weights and losses fp32) or auto
memory_format: channels_last  # activation layout in training: channels_last (NHWC) or contiguous
init_checkpoint: ''    # fine-tune from this checkpoint's weights (fresh optimizer); '' = none
