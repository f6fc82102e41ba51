# Issue 29: the paper's Table 4 at equal budget. Every variant starts from one model, the
# 0.9.1 teacher's image stream (and, where the variant has one, its lifted stream; the
# hand/touch stream starts at its zero init: init_streams: image), and trains with this one
# recipe: the same data (procedural families + the KIT and ContactDB training nine tenths,
# read from ../shared/meshes at generation time), steps, seed and learning rates. The variants
# differ only by the overrides in physgen_ros/train/ablation_variants.py:
#   full (this file), no_touch, vision_only, paper (model.lifted=false: no lifted stream, the
#   paper's configuration; our extensions off)
# Run all four one after another, resumable (each checkpoints every 100 steps):
#   nohup scripts/run_ablation.sh > runs/run_ablation.log 2>&1 &
# They must see the same shards: generate the training sets first (scripts/gen_real_shapes.sh)
# and do not add shards while the four run.
out: runs/flow_ablation_full
seed: 0
device: auto
resume: true
stage: finetune
ablation: full
init_from: runs/teacher_flow  # scripts/teacher_flow.sh
init_streams: image
precision: auto
vae: physgen_ros/weights/stage_a/vae
data:
  train: [datasets/grasp_train_s6, datasets/grasp_train_kit_s6, datasets/grasp_train_contactdb_s6]
  train_latents: [datasets/grasp_train_s6.latents, datasets/grasp_train_kit_s6.latents,
                  datasets/grasp_train_contactdb_s6.latents]
  val: [datasets/grasp_val, datasets/grasp_val_kit]
  val_latents: [datasets/grasp_val.latents, datasets/grasp_val_kit.latents]
  max_views: 1        # Table 4 is single-view
  batch_size: 4
  workers: 1
  val_examples: 48
  encode_batch_size: 8
optim:
  lr: 1.0e-4
  # the hand/touch encoder starts at zero and learns at 5× (as the lifted stream did in the
  # teacher's finetuning pieces); the blocks' hand cross-attention, also at zero, at the base
  # rate (lr_scale_prefixes match the start of a parameter's name)
  lr_scale_prefixes: [hand_encoder.]
  lr_scale: 5.0
  betas: [0.9, 0.999]
  weight_decay: 0.0
  grad_clip: 1.0
  ema_decay: 0.999
schedule:
  steps: 1500         # the budget of the shipped model's finetuning pieces; issue 29's minimum
  warmup: 100
  decay: cosine
  min_lr_ratio: 0.1
  log_every: 20
  save_every: 100
  val_every: 250
model:
  preset: small
  lifted: true
  lifted_depth_prior: true
loss:
  sigma_min: 1.0e-5
  p_uncond: 0.1
  physics: true
  lambda_ni: 1.0
  ni_warmup: 0
  lambda_c: 1.0
  tau: 0.1
  hand_sdf: stored
