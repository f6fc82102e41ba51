# Inference defaults shipped inside a Stage A folder (stage_a.json), read by
# Reconstructor.from_checkpoint; `physgen train ship --inference config/stage_a_inference.yaml`.
# Node parameters and CLI flags (steps, k, seed, guidance) override them per call.
k: 1
seed: 42
sampler:
  steps: 25              # TRELLIS
  time_shift: 3.0        # TRELLIS
  cfg_strength: 2.0      # TRELLIS's 5.0 was too strong for this model (issue 14). On
                         # 16 grasp_val views (eval/guidance_study.py; never the test views) CD
                         # 0.0202 / 0.0192 / 0.0177 / 0.0175 and interpenetration 5.04 / 3.58 /
                         # 2.36 / 1.60 cm³ at CFG 7 / 5 / 3 / 2; then paired on the 40 views of
                         # config/eval_ours.yaml against 5.0: CD 0.0206 -> 0.0162*, Voxel-IoU
                         # 0.270 -> 0.295*, interpenetration 1.85 -> 1.38 (CHANGELOG.md,
                         # 0.9.1; docs/results/v0.9.1_cfg2/). Below 2 not tried. Inside
                         # cfg_interval, as TRELLIS.
  cfg_interval: [0.5, 1.0]
  precision: auto        # bf16 only where measured faster on this CPU (models/precision.py)
  guidance:
    enabled: true
    lambda_ni: 30.0      # re-tuned on the lifted model (issue 14): λ_NI 30 and
                         # start_step 6 on 6 grasp_val views (seed-1 objects, never the test
                         # views; docs/history/training_log.md, "re-tuned on the lifted
                         # model"), then paired on the 40 views of config/eval_ours.yaml
                         # against λ_NI 10 / start 10: interpenetration 2.75 → 0.93 cm³,
                         # contact residual 3.10 → 2.28 mm, Voxel-IoU +0.010, CD −0.0003
                         # (CHANGELOG.md, 0.4.1; docs/results/v0.4.1_guidance/).
                         # Before it 10, raised from 1 on the stage-1 model (interpenetration
                         # −35 % on the 40 views).
                         # The direction of g is normalised, so only λ_NI : λ_C matters here.
    lambda_c: 1.0
    beta: 0.5
    eta: 0.1             # tuned on 5 held-out grasps (runs/guidance_study2.json;
                         # docs/history/training_log.md, "Inference defaults"):
    rho: 0.5             # eta 0.01 / rho 0.1 barely moved the energy (0.196 → 0.148)
    start_step: 6        # early estimates are too noisy to steer (supplementary); 10 before
                         # the lifted re-tune. On the 6 views, interpenetration 7.56 cm³ →
                         # 4.11 with λ_NI 30 alone, → 6.05 with start 6 alone, → 2.69 with
                         # both (19 of 25 steps guided: 7 fresh gradients instead of 5)
    interval: 3          # a fresh gradient every 3rd guided step (see sampler.py)
    normalize: true
    project_contact: true
    decoder: distilled   # for issue 15's FLOP budget: the guidance's energies through the
                         # shipped distilled decoder (guidance_decoder/, ~13.5 GFLOP a fresh
                         # gradient against ~43 through the VAE's); the mesh still comes from
                         # the VAE. Paired on the 40 views against `full` with the model then
                         # shipped (runs/study_cost, docs/results/v0.7.0/cost_study.md;
                         # CHANGELOG.md, 0.7.0): CD -0.00004 ± 0.0002, Voxel-IoU
                         # +0.0009 ± 0.0023 (not beyond the noise), contact residual 2.07 ->
                         # 2.32 mm (beyond it). `full` is the paper's.
    select: early        # for issue 15's K = 4 cost: best-of-K ranks the first guidance
                         # estimate and finishes only the best seed (sampler.py): K = 4 1.62x
                         # K = 1 instead of 3.25x (bench, bf16, contended); K = 1 (the default)
                         # is the same run
  refine:
    enabled: false       # hand-pose refinement (hand_refine.py); on for real robots with
    max_translation_m: 0.01   # uncalibrated hand-eye error
    max_rotation_rad: 0.05
    translation_step_m: 0.001
    rotation_step_rad: 0.005
