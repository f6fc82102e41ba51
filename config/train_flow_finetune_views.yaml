# Issue 28: the teacher finetuned on fused evidence of 1..3 frames of each grasp, so that the
# model reads what other views saw (the 1.0.0 student, trained on single views, does not: on
# grasp_val its reconstruction from fused evidence is no better than from the reference's
# evidence alone, and worse on thin objects). Starts from the teacher (scripts/teacher_flow.sh),
# not the shipped student: plain flow matching would bend the student's straight paths; a new
# student is distilled from this teacher afterwards (scripts/run_reflow.sh).
#   1. latents: physgen train encode --config config/train_flow_finetune_views.yaml
#   2. OMP_NUM_THREADS=1 nohup nice -n 5 physgen train flow --config config/train_flow_finetune_views.yaml &
#      (the same command resumes; a SIGTERM saves the step in flight)
out: runs/flow_finetune_views
seed: 0
device: auto
resume: true
stage: finetune
ablation: full
precision: auto
vae: physgen_ros/weights/stage_a/vae
init_from: runs/teacher_flow  # the teacher, not the shipped student (scripts/teacher_flow.sh)
data:
  # 6 views of every grasp (the fusion draws among them); the procedural families and the
  # nine tenths of the KIT scans (../shared/meshes, read at run time, never copied; issue 29)
  train: [datasets/grasp_train_s6, datasets/grasp_train_kit_s6]
  train_latents: [datasets/grasp_train_s6.latents, datasets/grasp_train_kit_s6.latents]
  # one view, as every model is scored: grasp_val's fm is the yardstick; the KIT tenth the
  # real-shape one
  val: [datasets/grasp_val, datasets/grasp_val_kit]
  val_latents: [datasets/grasp_val.latents, datasets/grasp_val_kit.latents]
  max_views: 3        # each example fuses 1..3 frames of its grasp (train/flow_data.py)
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
  steps: 1500         # the budget of a teacher finetuning piece (docs/DEVELOPING.md)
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
