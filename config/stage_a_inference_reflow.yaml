# Inference defaults for a reflowed student (config/train_flow_reflow.yaml; issue 15): a few
# Euler steps of one transformer call each (cfg_strength 0: the teacher's CFG is in the
# student), physics guidance over the short schedule, then the final contact correction
# (inference/sampler.py, beyond the paper). Tuned on the 16 grasp_val views 0,6,...,90 only
# (docs/history/training_log.md, "The final contact correction"; eval/guidance_study.py),
# never on the test views: η 0.1 → 0.2 (a larger guidance step: interpenetration), the
# contact projection off (the correction holds L_C; it saves a backward pass a gradient),
# 3 correction steps.
# The student of the CFG-2 teacher on those views: CD 0.0174 → 0.0162, contact residual
# 4.13 → 2.01 mm, interpenetration 0.69 → 0.61 cm³ (the first student defaults: η 0.1,
# projection on, no correction).
# Cost (small preset, distilled guidance decoder, `physgen bench stage-a`'s observation):
# 6 transformer calls 25.8 GFLOP + 3 fresh gradients and 3 corrections ~42 + hand encode
# 10.3 + final decode 16.5 + the condition's encoders ~1.5 = 96.3 GFLOP (measured).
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
    eta: 0.2
    rho: 0.5
    start_step: 1
    interval: 2
    normalize: true
    project_contact: false
    decoder: distilled
    select: early
    final_contact_steps: 3
    final_contact_gamma: 0.5
    final_contact_max: 0.05
    final_contact_lambda_ni: 0.0
  refine:
    enabled: false
    max_translation_m: 0.01
    max_rotation_rad: 0.05
    translation_step_m: 0.001
    rotation_step_rad: 0.005
