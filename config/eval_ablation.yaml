# Issue 29, the paper's Table 4 at equal budget: the four variants trained with one recipe
# (config/train_flow_ablation.yaml, physgen_ros/train/ablation_variants.py,
# scripts/run_ablation.sh) on the full preset's 40 clean views, beside the inference-time
# ablations of the shipped model (config/eval_inputs.yaml's methods) and the baseline. The
# variants are teachers (25 steps, CFG 2, the shipped guidance decoder): compare them with
# each other and with `teacher_091`, the 0.9.1 teacher they start from, sampled the same way
# (not with the 6-step student `ours`). Each variant is evaluated without the inputs its
# model was trained without (eval/predict.py trained_without: no_touch gets no touch,
# vision_only no hand stream and no touch); meta.json lists them.
#   physgen eval --config config/eval_ablation.yaml --out runs/eval_ablation [--shard I/N]
#   physgen compare runs/eval_ablation:vision_only runs/eval_ablation:no_touch   (and so on)
test: datasets/grasp_test        # the same 40 views as config/eval_full.yaml
samples_per_bin: 8
seeds: [42]
metric_kwargs: {n_emd_points: 1024}
methods: [ours, ours_no_touch, ours_no_hand, ours_vision_only, baseline]
checkpoint: null                 # null: the shipped Stage A model
bins: 5
k: 1
variants:
  full: runs/stage_a_ablation_full
  no_touch: runs/stage_a_ablation_no_touch
  vision_only: runs/stage_a_ablation_vision_only
  # the two trained (2026-12-22/25) before the no-touch data path stopped anchoring the
  # lifted depth prior at the contacts (train/flow_data.py touch=False): kept beside the
  # retrained ones, tabled from their records (docs/results/ablation/) without their weights
  no_touch_contact_anchor: runs/stage_a_ablation_no_touch_contact_anchor
  vision_only_contact_anchor: runs/stage_a_ablation_vision_only_contact_anchor
  paper: runs/stage_a_ablation_paper
  # the 0.9.1 teacher shipped with the same sampler: scripts/teacher_flow.sh, then
  #   physgen train ship --vae physgen_ros/weights/stage_a/vae --flow runs/teacher_flow \
  #     --out runs/stage_a_teacher091 --inference config/stage_a_inference.yaml \
  #     --version 0.9.1 --guidance-decoder physgen_ros/weights/stage_a/guidance_decoder
  teacher_091: runs/stage_a_teacher091
noise: []
noise_methods: [ours]
qualitative: 0
