# Full evaluation preset: the held-out grasp set, sized for this 2-core CPU (~40 min as two
# --shard processes and a final run; docs/results.md):
#   physgen eval --config config/eval_full.yaml --out runs/eval_full --shard 0/2 &
#   physgen eval --config config/eval_full.yaml --out runs/eval_full --shard 1/2
#   physgen eval --config config/eval_full.yaml --out runs/eval_full     # reuses, writes
# Re-running with the same --out resumes an interrupted run (records.partial*.jsonl).
test: datasets/grasp_test        # 1104 views: 46 held-out grasps × 24 views
samples_per_bin: 8               # ≤ 8 views per occlusion bin, spread over the folder: 40
seeds: [42]                      # one seed (the paper averages over seeds; the budget does not)
# EMD on 1024-point samples (exact assignment): 2048 took 3.4 s per pair on these meshes
metric_kwargs: {n_emd_points: 1024}
methods: [ours, ours_no_guidance, ours_no_touch, ours_no_hand, ours_vision_only, baseline]
# ours_no_touch / ours_no_hand / ours_vision_only: the shipped model with touch, its hand
# stream, or both left out at test time (eval/config.py INPUT_DROPS; issue 29)
checkpoint: null                 # null: the shipped Stage A model
bins: 5
k: 1
# Ablations (Table 4 analogue, issue 29): method name → Stage A folder (`physgen train ship`),
# each evaluated like `ours` without the inputs its model was trained without
# (eval/predict.py trained_without); a folder that does not exist is skipped and listed in
# meta.json. The four were trained with one recipe from one model
# (config/train_flow_ablation.yaml, scripts/run_ablation.sh) and are teachers (25 steps,
# CFG 2): compare them with each other and with `teacher_091`, the model they start from.
# Their clean run alone: config/eval_ablation.yaml.
variants:
  full: runs/stage_a_ablation_full
  no_touch: runs/stage_a_ablation_no_touch
  vision_only: runs/stage_a_ablation_vision_only
  paper: runs/stage_a_ablation_paper
  teacher_091: runs/stage_a_teacher091
# Robustness: each setting reruns `noise_methods` on perturbed inputs (eval/noise.py); the
# ground truth stays clean. tactile / hand_eye magnitudes in metres, mask in pixels.
noise:
  - {name: tactile_3mm, kind: tactile, magnitude: 0.003}
  - {name: tactile_5mm, kind: tactile, magnitude: 0.005}
  - {name: hand_eye_5mm, kind: hand_eye, magnitude: 0.005}
  - {name: hand_eye_1cm, kind: hand_eye, magnitude: 0.01}
  - {name: mask_2px, kind: mask, magnitude: 2}
  - {name: mask_5px, kind: mask, magnitude: 5}
noise_methods: [ours, baseline]
qualitative: 4          # rows of qualitative.png, spread over the occlusion bins
