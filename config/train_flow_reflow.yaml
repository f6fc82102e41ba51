# Issue 15: a few-step, CFG-free student by reflow (train/reflow.py). The
# shipped flow model is the teacher: its own sampler (25 Euler steps, CFG 5 in [0.5, 1], no
# physics guidance) maps a noise ε to a sample; the student, started from the teacher, is
# trained on the straight line between the two, so a few Euler steps of one transformer call
# each (no unconditional call: the teacher's CFG is in its samples) follow it. Physics
# guidance still acts on the student at inference. Figures and the plan: docs/DEVELOPING.md.
#   1. pairs (resumable; ~1 core-hour for 8 views x 300 objects):
#      OMP_NUM_THREADS=1 nice -n 5 physgen train reflow-pairs --config config/train_flow_reflow.yaml \
#        --flow physgen_ros/weights/stage_a/flow --inference config/stage_a_inference.yaml
#   2. OMP_NUM_THREADS=1 nice -n 5 physgen train flow --config config/train_flow_reflow.yaml
#   3. ship with config/stage_a_inference_reflow.yaml (few steps, cfg_strength 0) and pair it
#      on the 40 views against the shipped settings (scripts/study_cost.sh's way).
# Validation stays plain flow matching on real latents (grasp_val): a reflowed student is
# not scored by it (it learns another coupling); its measure is the 40-view paired table.
out: runs/flow_reflow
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
  train_pairs: [datasets/grasp_train_s6.reflow]
  val: [datasets/grasp_val]
  val_latents: [datasets/grasp_val.latents]
  batch_size: 4
  workers: 1
  val_examples: 48
  encode_batch_size: 8
optim:
  lr: 1.0e-4
  betas: [0.9, 0.999]
  weight_decay: 0.0
  grad_clip: 1.0
  ema_decay: 0.999
schedule:
  steps: 1000         # ~3 passes over 1240 pairs (4 views x 310 objects): 42 min beside a trainer
  warmup: 100
  decay: cosine
  min_lr_ratio: 0.1
  log_every: 20
  save_every: 100
  val_every: 250
model:
  preset: small
  lifted: true
  lifted_depth_prior: true  # as the teacher (init_from is widened if it is not)
loss:
  sigma_min: 1.0e-5
  p_uncond: 0.0        # the student is sampled with cfg_strength 0: no unconditional branch
  physics: true
  lambda_ni: 1.0
  ni_warmup: 0
  lambda_c: 1.0
  tau: 0.1
  hand_sdf: stored
