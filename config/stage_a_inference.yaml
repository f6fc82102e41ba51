# Inference defaults shipped inside a Stage A folder (stage_a.json), read by
# Reconstructor.from_checkpoint; `physgen train ship --inference config/stage_a_inference.yaml`.
# Node parameters and CLI flags (steps, k, seed, guidance) override them per call.
k: 1
seed: 42
sampler:
  steps: 25              # TRELLIS
  time_shift: 3.0        # TRELLIS
  cfg_strength: 5.0      # TRELLIS, inside cfg_interval
  cfg_interval: [0.5, 1.0]
  precision: auto        # bf16 only where measured faster on this CPU (models/precision.py)
  guidance:
    enabled: true
    lambda_ni: 10.0      # session 3: 1.0 → 10.0 cut interpenetration 31 % on the 40 views of
                         # config/eval_full.yaml, CD / IoU / residual no worse (docs/results.md)
    lambda_c: 1.0
    beta: 0.5
    eta: 0.1             # tuned on 5 held-out grasps (runs/guidance_study2.json, docs/training.md):
    rho: 0.5             # eta 0.01 / rho 0.1 barely moved the energy (0.196 → 0.148)
    start_step: 10       # early estimates are too noisy to steer (supplementary)
    interval: 3          # a fresh gradient every 3rd guided step (see sampler.py)
    normalize: true
    project_contact: true
  refine:
    enabled: false       # hand-pose refinement (hand_refine.py); on for real robots with
    max_translation_m: 0.01   # uncalibrated hand-eye error
    max_rotation_rad: 0.05
    translation_step_m: 0.001
    rotation_step_rad: 0.005
