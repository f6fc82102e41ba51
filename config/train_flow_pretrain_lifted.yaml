# Issue 14, stage 1 of the 10x run: flow pretraining with the lifted mask-evidence stream, from
# scratch, on the 10x pretraining set (2400 train objects x 4 views, datasets/pretrain_train_s6;
# no object of the test splits, catalog.PROTECTED_TEST_OBJECTS), in the latent space of the
# shipped VAE.
#   1. latents (resumable):
#        physgen train encode --config config/train_flow_pretrain_lifted.yaml
#   2. train; the same command resumes from <out>/train_state.pt:
#        OMP_NUM_THREADS=1 nice -n 5 physgen train flow --config config/train_flow_pretrain_lifted.yaml
# 10000 steps x batch 8 = 80 000 samples (the shipped model saw ~25 000 in both stages).
out: runs/flow_pretrain_lifted
seed: 0
device: auto
resume: true
stage: pretrain
precision: auto        # bf16 only where measured faster on this CPU (models/precision.py)
vae: physgen_ros/weights/stage_a/vae   # the shipped Structure-VAE (its latents, its decoder)
pretrain_masks: true
data:
  train: [datasets/pretrain_train_s6]
  train_latents: [datasets/pretrain_train_s6.latents]
  # validation on objects of another seed (never in any seed-0 set), not on the test views:
  #   physgen data generate --kind pretrain --split test --out datasets/pretrain_val \
  #     --objects 20 --views 2 --seed 1 --workers 1 --compact
  val: [datasets/pretrain_val]
  val_latents: [datasets/pretrain_val.latents]
  batch_size: 8
  workers: 1           # loading (lifted evidence, touch, decoding) off the training thread
  val_examples: 40
  encode_batch_size: 8
optim:
  lr: 4.0e-4
  betas: [0.9, 0.999]
  weight_decay: 0.0
  grad_clip: 1.0
  ema_decay: 0.999
schedule:
  steps: 10000
  warmup: 300
  decay: cosine
  min_lr_ratio: 0.1
  log_every: 20
  save_every: 100
  val_every: 500
model:
  preset: small
  lifted: true         # false: the paper's model (image tokens only)
loss:
  sigma_min: 1.0e-5
  time_mean: 1.0
  time_std: 1.0
  p_uncond: 0.1
