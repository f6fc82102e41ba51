# Flow transformer, `small` preset, stage 1: pretraining on clean renders (image stream only).
#   1. latents, once per (dataset, VAE) — resumable, refused when the VAE changed:
#        python -m physgen_ros.train.flow --encode --config config/train_flow_pretrain_small.yaml
#   2. train (re-running the same command resumes from <out>/train_state.pt):
#        physgen train flow --config config/train_flow_pretrain_small.yaml [section.key=value ...]
#        torchrun --nproc_per_node 4 -m physgen_ros.train.flow \
#          --config config/train_flow_pretrain_small.yaml
# Unknown keys are errors; anything left out keeps the default of FlowTrainConfig.
# The exported EMA checkpoint <out>/model is the init_from of config/train_flow_finetune_small.yaml.
out: runs/flow_pretrain_small
seed: 0
device: cpu            # cpu | cuda (one GPU per torchrun process)
resume: true
stage: pretrain        # the model is built vision-only (ablation: null)
precision: auto       # bf16 autocast where measured faster on this CPU (models/precision.py); also for latents
vae: runs/vae_small/model   # the trained Structure-VAE (its latent shape fixes the flow's)
pretrain_masks: true   # also feed the canvas masks (silhouette, empty hand mask)
data:
  train: [datasets/pretrain_train]
  train_latents: [datasets/pretrain_train.latents]
  val: [datasets/pretrain_test]
  val_latents: [datasets/pretrain_test.latents]
  batch_size: 8        # per process
  workers: 1
  val_examples: 80
  encode_batch_size: 8
optim:
  lr: 2.0e-4
  betas: [0.9, 0.999]
  weight_decay: 0.0
  grad_clip: 1.0
  ema_decay: 0.999
schedule:
  steps: 20000
  warmup: 500
  decay: cosine
  min_lr_ratio: 0.1
  log_every: 20
  save_every: 500
  val_every: 1000
model:
  preset: small        # tiny | small | base; sizes below override the preset
  # patch_size: 2
  # image: {canvas: 128, width: 128}
  # hand: {touch_channels: 16, width: 128}
loss:
  sigma_min: 1.0e-5    # TRELLIS
  time_mean: 1.0       # logit-normal t (TRELLIS); t = 1 is noise
  time_std: 1.0
  p_uncond: 0.1        # condition dropout for classifier-free guidance
