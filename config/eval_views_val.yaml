# Fusion by number of views on the validation grasps (not the test set): for choices of the
# multi-view path (the carve's depth band, guidance) without tuning to the 40 test views.
#   physgen eval --config config/eval_views_val.yaml --out runs/eval_views_val
test: datasets/grasp_val         # 96 views: 24 grasps × 4 views (seed 1)
samples_per_bin: 4
seeds: [42]
metric_kwargs: {n_emd_points: 1024}
methods: [ours, baseline]
checkpoint: null
bins: 5
k: 1
variants: {}
noise: []
qualitative: 0
views: [1, 3]
depth_prior: reference
