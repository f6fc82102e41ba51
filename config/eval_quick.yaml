# Quick preset (minutes on a 2-core CPU): a few held-out samples, one seed, one noise setting
# of each kind (each setting reruns every method).
#   physgen eval --config config/eval_quick.yaml --out runs/eval_quick   (or --quick with any config)
test: datasets/grasp_test
max_samples: 6
seeds: [42]
methods: [ours, ours_no_guidance, baseline]
checkpoint: null
bins: 5
k: 1
variants: {}            # e.g. vision_only: runs/stage_a_s400_vision_only (see eval_full.yaml)
metric_kwargs: {n_emd_points: 1024}   # as eval_full: exact EMD on 2048 points is ~3 s a pair
noise_methods: [ours, baseline]
noise:
  - {name: tactile_3mm, kind: tactile, magnitude: 0.003}
  - {name: hand_eye_5mm, kind: hand_eye, magnitude: 0.005}
  - {name: mask_2px, kind: mask, magnitude: 2}
qualitative: 6
