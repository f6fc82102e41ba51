# Inference defaults for a reflowed student (config/train_flow_reflow.yaml; issue 15, session
# 14): a few Euler steps of one transformer call each (cfg_strength 0: the teacher's CFG is in
# the student), physics guidance as shipped but over the short schedule. Untuned starting
# point: tune eta / rho / start_step / interval on grasp_val (eval/guidance_study.py), never
# on the test views, then pair on the 40 views of config/eval_ours.yaml.
# Cost at these settings (small preset, distilled guidance decoder): 6 calls x ~4.3 GFLOP +
# 3 fresh gradients x ~13.5 + hand encode 10.3 + final decode 16.5 ~ 95 GFLOP.
k: 1
seed: 42
sampler:
  steps: 6
  time_shift: 3.0
  cfg_strength: 0.0
  cfg_interval: [0.5, 1.0]
  precision: auto
  guidance:
    enabled: true
    lambda_ni: 30.0
    lambda_c: 1.0
    beta: 0.5
    eta: 0.1
    rho: 0.5
    start_step: 1
    interval: 2
    normalize: true
    project_contact: true
    decoder: distilled
    select: early
  refine:
    enabled: false
    max_translation_m: 0.01
    max_rotation_rad: 0.05
    translation_step_m: 0.001
    rotation_step_rad: 0.005
