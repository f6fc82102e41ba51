# Issue 15: a small decoder distilled from the shipped VAE's, for the guidance's gradients
# (train/distill.py). Inputs: the grasp sets' object latents (the flow model's targets) plus
# noise of a random scale up to noise_std × the per-channel latent std; target: the frozen
# decoder's SDF. Widths 8/16/32 (the VAE's 8/32/64): ~5 GFLOP a 64³ decode instead of 16.4.
#   OMP_NUM_THREADS=1 nice -n 5 physgen train distill --config config/train_guidance_decoder.yaml
#   (the same command resumes; SIGTERM saves the step in flight)
# Then: physgen train ship ... --guidance-decoder runs/guidance_decoder/model, and the paired
# evaluation of guidance.decoder: distilled against full (docs/DEVELOPING.md) decides.
out: runs/guidance_decoder_next   # the next piece, after the shipped one
seed: 0
device: auto
resume: true
precision: auto
teacher: physgen_ros/weights/stage_a/vae
# each piece goes on from the shipped student (runs/ does not always survive between sessions)
init_from: physgen_ros/weights/stage_a/guidance_decoder
latent_keys: [object_latent]
noise_std: 0.5
band: 0.3              # 3× the saturation τ of L_NI: the band the energies read
data:
  train: [datasets/grasp_train_s6.latents]
  val: [datasets/grasp_val.latents]
  batch_size: 4        # a step at batch 8 costs ~250 GFLOP (teacher 131, student 120):
                       # 20.7 s with a third of a core, ~5 s alone
  workers: 1
  val_examples: 48
optim:
  lr: 3.0e-4          # a continuation (the from-scratch piece stopped at lr 1.9e-4 of 1e-3)
  betas: [0.9, 0.999]
  weight_decay: 0.0
  grad_clip: 1.0
  ema_decay: 0.999
schedule:
  steps: 1000         # one piece (1.7-1.9 s a step beside the trainer in bf16)
  warmup: 100
  decay: cosine
  min_lr_ratio: 0.1
  log_every: 20
  save_every: 100
  val_every: 500
model:
  channels: [8, 16, 32]
  blocks: [0, 1, 1]
  middle_blocks: 2
