# Structure-VAE `small`, stage 2: the decoder alone, on posterior means (encoder frozen).
#   physgen train vae --config config/train_vae_small_decoder.yaml [section.key=value ...]
# Why (docs/history/training_log.md, "stage 2: the decoder on posterior means"): the jointly
# trained VAE (config/train_vae_small.yaml) kept its posterior σ ≈ 0.95 against latent means
# of std 0.1–0.6, so its decoder learnt to decode noisy latents and decoded the noiseless
# mean — what the flow model is trained on and generates — 0.3 voxel too fat. Freezing the
# encoder keeps the latent space, so the latent folders and flow models made on `init_from`
# stay valid (their check is the encoder's sha256). Re-running the same command resumes from
# <out>/train_state.pt.
out: runs/vae_small_decoder
init_from: runs/vae_small/model
train_parts: decoder
seed: 0
device: cpu
resume: true
sdf_keys: [object_sdf, hand_sdf]
precision: auto
data:
  # + 2000 more train-split objects, one view each (new instances, none of the test split's):
  # the joint stage saw ~460 distinct object shapes.
  train: [datasets/pretrain_train, datasets/pretrain_train_more, datasets/grasp_train]
  val: [datasets/pretrain_test, datasets/grasp_test]
  batch_size: 4
  workers: 1
  val_examples: 32
optim:
  lr: 2.0e-4
  betas: [0.9, 0.999]
  weight_decay: 0.0
  grad_clip: 1.0
  ema_decay: 0.995
schedule:
  steps: 3000
  warmup: 100
  decay: cosine
  min_lr_ratio: 0.1
  log_every: 20
  save_every: 100
  val_every: 250
model:
  preset: small
loss:
  l1: 10.0
  eikonal: 0.1
  normal: 0.1
  kl: 1.0e-6
  band_voxels: 2.0
  truncation_voxels: 4.0
