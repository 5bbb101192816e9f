model:
  variant: monet
  image_channels: 1
  image_size: 224
  map_channels: 3
  map_size: 64
  cnn_channels: 64
  pos_channels: 1
  attn_dropout: 0.3
  mlp_ratio: 2.0
  attn_dim: 64
  map_feature_dim: 64
  planning_token_dim: 64
  planning_readout: mean
  planning_norm: token
  latent_dim: 16
  latent_softmax: false
  latent_temperature: 1.0
  control_pre_hidden:
  - 256
  - 256
  control_post_hidden: []
  action_dim: 2
loss:
  lambda_tau: 0.1
  lambda_lgc: 0.25
  kappa: 0.5
  pairing: all
  pair_features: centred
optim:
  lr: 0.0001
  betas:
  - 0.9
  - 0.999
  eps: 1.0e-08
  weight_decay: 0.0
  grad_clip: 50.0
schedule:
  kind: cosine
  warmup_steps: 50
  final_factor: 0.1
data:
  source: /work/data/lever_side/car-seed1/ds
  synthetic_train_size: 4096
  synthetic_val_size: 1024
  num_workers: 0
  augment:
    enabled: true
    probability: 0.5
    min_shift_px: 50
    max_shift_px: 100
    steer_per_px: 0.004
    straight_threshold: 0.1
  balance_tasks: true
  task_weights:
    CA: 3
  intervention_weight: 1.0
seed: 1
batch_size: 32
max_steps: 2000
stop_step: 0
eval_every: 250
checkpoint_every: 250
keep_checkpoints: 2
val_batch_size: 64
max_val_batches: 16
log_every: 20
quiet: true
threads: 1
precision: bf16
memory_format: channels_last
init_checkpoint: /work/main/study/reference/rebuild-seed1/stage5.pt
init_centre_latent: 2000
