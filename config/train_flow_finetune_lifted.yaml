# Issue 14, stage 2 of the 10x run: finetuning on grasp scenes (I_o, masks, hand
# latent, touch, lifted evidence, L_FM + λ_NI·L_NI + λ_C·L_C) from the lifted pretraining.
#   1. latents: physgen train encode --config config/train_flow_finetune_lifted.yaml
#   2. OMP_NUM_THREADS=1 nice -n 5 physgen train flow --config config/train_flow_finetune_lifted.yaml
#      (the same command resumes)
# 12000 steps x batch 4 = 48 000 samples; with pretraining's 80 000 that is 128 000 (issue 14
# asks >= 125 000; the shipped model saw ~25 000). Validation on grasp views of seed-1
# objects, never on the test views:
#   physgen data generate --kind grasp --split test --out datasets/grasp_val --objects 12 \
#     --grasps-per-object 2 --views 4 --seed 1 --workers 1 --compact
out: runs/flow_finetune_lifted
seed: 0
device: auto
resume: true
stage: finetune
ablation: full
precision: auto
vae: physgen_ros/weights/stage_a/vae
init_from: runs/flow_pretrain_lifted/model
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
  lr: 2.0e-4
  betas: [0.9, 0.999]
  weight_decay: 0.0
  grad_clip: 1.0
  ema_decay: 0.999
schedule:
  steps: 12000
  warmup: 200
  decay: cosine
  min_lr_ratio: 0.1
  log_every: 20
  save_every: 100
  val_every: 500
model:
  preset: small
  lifted: true
loss:
  sigma_min: 1.0e-5
  p_uncond: 0.1
  physics: true
  lambda_ni: 1.0
  ni_warmup: 1000
  lambda_c: 1.0
  tau: 0.1
  hand_sdf: stored
