# Ours only on the full preset's 40 clean views (~3.5 min at two threads): for comparing a
# Stage A folder (another VAE, flow model or inference defaults) with the shipped one, paired
# per view. `physgen eval --config config/eval_ours.yaml --out runs/eval_X` (edit checkpoint).
test: datasets/grasp_test        # 1104 views: 46 held-out grasps × 24 views
samples_per_bin: 8               # ≤ 8 views per occlusion bin, spread over the folder: 40
seeds: [42]                      # one seed (the paper averages over seeds; the budget does not)
metric_kwargs: {n_emd_points: 1024}
methods: [ours]
checkpoint: null                 # null: the shipped Stage A model; or a Stage A folder
bins: 5
k: 1
variants: {}
noise: []
noise_methods: [ours]
qualitative: 0
