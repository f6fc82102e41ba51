# Issue 14: the lifted stream added to the SHIPPED flow model and finetuned on grasp
# scenes, one session at a time (scripts/run_session.sh; docs/DEVELOPING.md). The lifted
# stream is zero-initialised (models/flow.py), so at step 0 this model computes exactly what
# the shipped one does (its fm on this validation set is the yardstick). Why not the
# from-scratch lifted pretraining of config/train_flow_pretrain_lifted.yaml: its ~15 h of one core only pay off
# when data and runs survive between sessions, and in six of the first seven they did not; a
# warm start that ships when it beats the shipped model carries the run forward through git.
#   1. latents: physgen train encode --config config/train_flow_finetune_lifted_warm.yaml
#   2. OMP_NUM_THREADS=1 nice -n 5 physgen train flow --config config/train_flow_finetune_lifted_warm.yaml
#      (the same command resumes; a SIGTERM saves the step in flight)
# Validation on grasp views of seed-1 objects (never the test views).
out: runs/flow_finetune_lifted_warm
seed: 0
device: auto
resume: true
stage: finetune
ablation: full
precision: auto
vae: physgen_ros/weights/stage_a/vae
init_from: runs/teacher_flow  # the teacher, not the shipped student (scripts/teacher_flow.sh)
data:
  train: [datasets/grasp_train_s6]
  train_latents: [datasets/grasp_train_s6.latents]
  val: [datasets/grasp_val]
  val_latents: [datasets/grasp_val.latents]
  batch_size: 4
  workers: 1
  val_examples: 48
  encode_batch_size: 8
optim:
  lr: 1.0e-4           # half the shipped finetuning's peak: it starts from a trained model
  # the lifted stream starts at zero: at 1e-4 its output layer had moved to a norm of 0.01
  # after 100 steps, so it learns at the from-scratch pretraining's pace instead
  lr_scale_prefixes: [lifted_encoder.]
  lr_scale: 5.0
  betas: [0.9, 0.999]
  weight_decay: 0.0
  grad_clip: 1.0
  ema_decay: 0.999
schedule:
  steps: 2000         # set per session (docs/DEVELOPING.md); the last piece stopped at
                      # 1750 of 2000 and shipped (2.3-2.6 s a step, one thread beside the
                      # reflow run)
  warmup: 100
  decay: cosine
  min_lr_ratio: 0.1
  log_every: 20
  save_every: 100
  val_every: 250
model:
  preset: small
  lifted: true
  # the fifth lifted channel, the baseline's depth prior (geometry/lifted.py): nothing else
  # bounds a hidden object's back. Zero-initialised on a four-channel model (models/flow.py
  # widen_lifted_inputs), so step 0 is still exactly that model; false: the four channels of
  # the first lifted models
  lifted_depth_prior: true
loss:
  sigma_min: 1.0e-5
  p_uncond: 0.1
  physics: true
  lambda_ni: 1.0
  ni_warmup: 0         # the shipped model was trained with λ_NI = 1 already
  lambda_c: 1.0
  tau: 0.1
  hand_sdf: stored
