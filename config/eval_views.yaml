# Fusion by number of views on the full preset's 40 held-out views (the same test set and
# sample choice as config/eval_full.yaml, so the one-view rows pair with it): ours and the
# geometric baseline (a multi-view carve with several frames) fusing 1 and 3 frames of each
# grasp (the reference and the next two views of its grasp), clean and with the 1 cm
# hand-eye error drawn anew for every frame. ~40 min as two --shard processes and a final run:
#   physgen eval --config config/eval_views.yaml --out runs/eval_views --shard 0/2 &
#   physgen eval --config config/eval_views.yaml --out runs/eval_views --shard 1/2
#   physgen eval --config config/eval_views.yaml --out runs/eval_views
test: datasets/grasp_test        # 1104 views: 46 held-out grasps × 24 views
samples_per_bin: 8
seeds: [42]
metric_kwargs: {n_emd_points: 1024}
methods: [ours, baseline]
checkpoint: null
bins: 5
k: 1
variants: {}
noise:
  - {name: hand_eye_1cm, kind: hand_eye, magnitude: 0.01}
noise_methods: [ours, baseline]
qualitative: 4
views: [1, 3]
depth_prior: reference
