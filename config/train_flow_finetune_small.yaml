# Flow transformer, `small` preset, stage 2: finetuning on grasp scenes with I_o, masks, hand
# latent, touch, and the physics-aware losses (L = L_FM + λ_NI(step)·L_NI + λ_C·L_C).
#   1. latents, once per (dataset, VAE) — resumable, refused when the VAE changed:
#        python -m physgen_ros.train.flow --encode --config config/train_flow_finetune_small.yaml
#   2. train (needs the pretrained checkpoint; re-running resumes from <out>/train_state.pt):
#        physgen train flow --config config/train_flow_finetune_small.yaml [section.key=value ...]
#   Ablations (use a new out folder for each):
#        ... ablation=vision_only | no_touch | contact_only | distance_only  out=runs/flow_ft_X
#        ... loss.physics=false out=runs/flow_ft_nophys          (no physics losses)
# Unknown keys are errors; anything left out keeps the default of FlowTrainConfig.
out: runs/flow_finetune_small
seed: 0
device: cpu
resume: true
stage: finetune
ablation: full         # full | vision_only | no_touch | contact_only | distance_only
precision: auto       # bf16 autocast where measured faster on this CPU (models/precision.py); also for latents
vae: runs/vae_small/model
init_from: runs/flow_pretrain_small/model   # image stream from pretraining; hand stream zero-init
data:
  train: [datasets/grasp_train]
  train_latents: [datasets/grasp_train.latents]
  val: [datasets/grasp_test]
  val_latents: [datasets/grasp_test.latents]
  batch_size: 4
  workers: 1
  val_examples: 64
  encode_batch_size: 8
optim:
  lr: 1.0e-4           # finetuning: half the pretraining rate
  betas: [0.9, 0.999]
  weight_decay: 0.0
  grad_clip: 1.0
  ema_decay: 0.999
schedule:
  steps: 10000
  warmup: 200
  decay: cosine
  min_lr_ratio: 0.1
  log_every: 20
  save_every: 500
  val_every: 1000
model:
  preset: small        # must match the pretrained checkpoint outside the hand stream
loss:
  sigma_min: 1.0e-5
  p_uncond: 0.1
  physics: true        # false: the "no physics losses" ablation
  lambda_ni: 1.0       # untuned; linearly warmed up over ni_warmup updates
  ni_warmup: 2000
  lambda_c: 1.0        # untuned; fixed
  tau: 0.1             # ψ_τ saturation of eq. (saturation)
  hand_sdf: stored     # hand volume for L_NI: stored S_h (exact) | decoded D(x_{0,h}) (paper)
