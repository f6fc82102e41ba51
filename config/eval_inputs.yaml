# Issue 29, "what the inputs do at inference": the shipped model on the full preset's 40 clean
# views with every input, then with touch, its hand stream, or both left out at test time
# (eval/config.py INPUT_DROPS), beside the geometric baseline. The paper's Table 4 order
# (vision-only < no-touch < full) read without retraining; paired per view with
#   physgen compare RUN:ours_vision_only RUN:ours   (and the other pairs)
#   physgen eval --config config/eval_inputs.yaml --out runs/eval_inputs [--shard I/N]
test: datasets/grasp_test        # the same 40 views as config/eval_full.yaml
samples_per_bin: 8
seeds: [42]
metric_kwargs: {n_emd_points: 1024}
methods: [ours, ours_no_touch, ours_no_hand, ours_vision_only, baseline]
checkpoint: null                 # null: the shipped Stage A model
bins: 5
k: 1
variants: {}
noise: []
noise_methods: [ours]
qualitative: 0
