#!/usr/bin/env bash
# Issue 29: the four variants of config/train_flow_ablation.yaml one after another, each from
# the 0.9.1 teacher's image stream, on one core; resumable (rerun it: finished runs return at
# once, a run cut off resumes from its last checkpoint). Then ships each into
# runs/stage_a_ablation_V with the teacher's sampler (25 steps, CFG) and the shipped distilled
# guidance decoder: the same guidance for all four.
#   nohup scripts/run_ablation.sh > runs/run_ablation.log 2>&1 &
# or some of them, e.g. two at once on two cores:
#   nohup scripts/run_ablation.sh full vision_only > runs/run_ablation_a.log 2>&1 &
#   nohup scripts/run_ablation.sh no_touch paper > runs/run_ablation_b.log 2>&1 &
# THREADS=2 for one run alone on the machine (1.3-1.6x one thread, DEVELOPING "Measured step
# times"): two runs at one thread each train more in the same time, one alone ends sooner.
# ENCODE=loader: no latent sidecars; the run's loader worker encodes each example on the
# other core while the trainer steps on one (train/loader_latents.py): for one variant on a
# freshly generated disk, it saves the ~95 core-minutes of `physgen train encode`.
# VAL=none: no validation (it does not change the trained model: its own seed stream, no
# checkpoint chosen by it), for when the validation sets are not made yet.
set -eu
cd "$(dirname "$0")/.." && source .venv/bin/activate
export OMP_NUM_THREADS=${THREADS:-1}
# one data set for all four: the three training sets complete, and the procedural one at its
# shard 0 (75 objects), as when the variants were planned
complete() {  # folder, shards it must have
  n=$(ls "datasets/$1"/shard_[0-9][0-9][0-9][0-9][0-9].npz 2>/dev/null | wc -l)
  if [ "$n" -ne "$2" ]; then echo "datasets/$1 has $n shards, not $2: finish it first" >&2; exit 1; fi
}
complete grasp_train_s6 75
complete grasp_train_kit_s6 113
complete grasp_train_contactdb_s6 39
scripts/teacher_flow.sh
EXTRA=()
if [ "${ENCODE:-sidecar}" = loader ]; then
  EXTRA+=(data.encode_in_loader=true "data.train_latents=[]" "data.val_latents=[]")
else
  physgen train encode --config config/train_flow_ablation.yaml
fi
if [ "${VAL:-}" = none ]; then EXTRA+=("data.val=[]" "data.val_latents=[]"); fi
VARIANTS="${*:-full no_touch vision_only paper}"
for V in $VARIANTS; do
  # shellcheck disable=SC2046
  nice -n 5 physgen train flow --config config/train_flow_ablation.yaml \
    $(python -m physgen_ros.train.ablation_variants $V) "${EXTRA[@]}" >> runs/flow_ablation_$V.log 2>&1
  [ -d runs/stage_a_ablation_$V ] || physgen train ship --vae physgen_ros/weights/stage_a/vae \
    --flow runs/flow_ablation_$V/model --out runs/stage_a_ablation_$V \
    --inference config/stage_a_inference.yaml --version "0.0.0-ablation-${V//_/-}" \
    --guidance-decoder physgen_ros/weights/stage_a/guidance_decoder
done
