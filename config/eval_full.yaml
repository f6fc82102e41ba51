# Full evaluation preset: every held-out grasp sample, three seeds (paper: averaged over seeds).
#   physgen eval --config config/eval_full.yaml --out runs/eval_full   [--no-noise]
test: datasets/grasp_test
seeds: [42, 43, 44]
methods: [ours, ours_no_guidance, baseline]
checkpoint: null        # null: the shipped Stage A model
bins: 5
k: 1
# Ablations (Table 4 analogue): method name → Stage A folder (`physgen train ship`), each
# evaluated like `ours`; a folder that does not exist is skipped and listed in meta.json.
variants:
  vision_only: runs/stage_a_vision_only
  no_touch: runs/stage_a_no_touch
  contact_only: runs/stage_a_contact_only
  distance_only: runs/stage_a_distance_only
  no_physics: runs/stage_a_no_physics
# Robustness: each setting reruns every method on perturbed inputs (eval/noise.py); the
# ground truth stays clean. tactile / hand_eye magnitudes in metres, mask in pixels.
noise:
  - {name: tactile_3mm, kind: tactile, magnitude: 0.003}
  - {name: tactile_5mm, kind: tactile, magnitude: 0.005}
  - {name: hand_eye_5mm, kind: hand_eye, magnitude: 0.005}
  - {name: hand_eye_1cm, kind: hand_eye, magnitude: 0.01}
  - {name: mask_2px, kind: mask, magnitude: 2}
  - {name: mask_5px, kind: mask, magnitude: 5}
qualitative: 8          # rows of qualitative.png, spread over the occlusion bins
