# Structure-VAE, `small` preset: the CPU-trainable default.
#   physgen train vae --config config/train_vae_small.yaml [section.key=value ...]
#   torchrun --nproc_per_node 4 -m physgen_ros.train.vae --config config/train_vae_small.yaml
# Unknown keys are errors; anything left out keeps the default of VAETrainConfig.
# Re-running the same command resumes from <out>/train_state.pt.
out: runs/vae_small
seed: 0
device: cpu            # cpu | cuda (one GPU per torchrun process)
resume: true
# Every one of these arrays a sample holds is one training example (objects and hands mixed
# uniformly: a grasp dataset gives half hands).
sdf_keys: [object_sdf, hand_sdf]
precision: auto       # bf16 autocast where measured faster on this CPU (models/precision.py)
data:
  # `physgen data generate` folders: pretraining renders and grasp scenes (train split);
  # held-out objects for validation and the IoU figure.
  train: [datasets/pretrain_train, datasets/grasp_train]
  val: [datasets/grasp_test]
  batch_size: 4        # per process; ~1.9 s per step on 2 CPU cores at 64³
  workers: 1
  val_examples: 64
optim:
  lr: 2.0e-4           # above TRELLIS's 1e-4: a small model, a short run, warmup + cosine
  betas: [0.9, 0.999]
  weight_decay: 0.0
  grad_clip: 1.0
  ema_decay: 0.999     # TRELLIS 0.9999 suits 10⁵+ steps; a CPU run is ~10⁴
schedule:
  steps: 20000
  warmup: 500
  decay: cosine
  min_lr_ratio: 0.1
  log_every: 20
  save_every: 500
  val_every: 1000
model:
  preset: small        # tiny | small | base; any VAEConfig field may be overridden here
loss:
  l1: 10.0             # with truncation the L1 is a mean over mostly-exact voxels: weighted up so it, not the offset-blind normal term, leads
  eikonal: 0.1
  normal: 0.1
  kl: 1.0e-6
  band_voxels: 2.0
  truncation_voxels: 4.0   # clamped L1 + eikonal within |S| < 4 voxels (see models/vae_loss.py)
