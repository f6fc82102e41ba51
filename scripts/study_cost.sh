#!/usr/bin/env bash
# Issue 15's quality study, as one resumable command (it reuses an existing reference run,
# runs the variants cheapest first, and can be split):
#   nohup scripts/study_cost.sh > runs/study_cost.log 2>&1 &
#   REFERENCE=runs/eval_shipped VARIANTS="heun6_distilled_i1 heun8_distilled_i2" scripts/study_cost.sh
#   FLOW=runs/flow_reflow/model VARIANTS=reflow6_distilled_i2 ... (a student: FLOW is the flow
#   model the variants ship with; default the shipped one)
# 1. distils the guidance decoder (config/train_guidance_decoder.yaml; needs the grasp latents
#    of datasets/grasp_train_s6.latents and datasets/grasp_val.latents, scripts/run_session.sh
#    makes them; resumes, and returns at once when its steps are done);
# 2. assembles one Stage A folder per sampler variant below (the shipped VAE and flow model,
#    config/stage_a_inference.yaml with the variant's sampler fields replaced);
# 3. runs each through config/eval_ours.yaml (ours on the full preset's 40 views; resumes)
#    and pairs it with the reference (the shipped settings) by `physgen compare`. REFERENCE:
#    an existing evaluation of the shipped Stage A folder on those views with its own
#    settings (its `ours` rows; e.g. the full preset's run of the shipped model: the
#    evaluation is deterministic: a rerun matched to the last digit), instead of running
#    `reference` again;
# 4. `physgen bench stage-a` on each (GFLOP per run, peak-normalised) into runs/study_cost/.
# Read runs/study_cost/summary.md: a variant passes when CD and Voxel-IoU are not worse
# beyond the per-view noise (no "*" against it) at ≤ 100 GFLOP. Two processes with disjoint
# VARIANTS use the two cores; the last one to finish writes the whole summary.
set -u
cd "$(dirname "$0")/.."; source .venv/bin/activate
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
STAGE=physgen_ros/weights/stage_a
OUT=runs/study_cost
mkdir -p $OUT
log() { echo "[study_cost $(date +%H:%M:%S)] $*"; }

# DISTILL=0 skips it (the variants then use GUIDE, e.g. the shipped decoder)
if [ "${DISTILL:-1}" != 0 ]; then
  physgen train distill --config config/train_guidance_decoder.yaml >> $OUT/distill.log 2>&1 || {
    log "distillation stopped (exit $?): see $OUT/distill.log"; exit 1; }
fi

# name: sampler fields (JSON) replacing config/stage_a_inference.yaml's. The guidance starts
# at the same fraction of the schedule as the defaults' (start 6 of 25).
# heun6_distilled_i2 (3 fresh gradients) is the one the ≤ 100 GFLOP budget allows
# (docs/history/status_log.md, "Next steps, in order")
declare -A PATCH=(
  [reference]='{}'   # the shipped defaults, whatever they are
  [euler25_distilled]='{"guidance": {"decoder": "distilled"}}'
  [euler12_distilled_i2]='{"steps": 12, "guidance": {"decoder": "distilled", "start_step": 3, "interval": 2}}'
  [heun8_distilled_i2]='{"steps": 8, "solver": "heun", "guidance": {"decoder": "distilled", "start_step": 2, "interval": 2}}'
  [heun6_distilled_i1]='{"steps": 6, "solver": "heun", "guidance": {"decoder": "distilled", "start_step": 1, "interval": 1}}'
  [heun6_distilled_i2]='{"steps": 6, "solver": "heun", "guidance": {"decoder": "distilled", "start_step": 1, "interval": 2}}'
  # to tell the solver's share of heun6_distilled_i2's loss from the student's
  # (decoder named: the shipped defaults say distilled)
  [heun6_full_i2]='{"steps": 6, "solver": "heun", "guidance": {"decoder": "full", "start_step": 1, "interval": 2}}'
  [heun10_distilled_i2]='{"steps": 10, "solver": "heun", "guidance": {"decoder": "distilled", "start_step": 2, "interval": 2}}'
  # a reflowed student (FLOW=runs/flow_reflow/model; config/train_flow_reflow.yaml):
  # one transformer call a step (no CFG), config/stage_a_inference_reflow.yaml's schedule
  [reflow6_distilled_i2]='{"steps": 6, "cfg_strength": 0.0, "guidance": {"decoder": "distilled", "start_step": 1, "interval": 2}}'
  [reflow8_distilled_i3]='{"steps": 8, "cfg_strength": 0.0, "guidance": {"decoder": "distilled", "start_step": 1, "interval": 3}}'
)
ALL="heun6_distilled_i2 heun6_distilled_i1 heun8_distilled_i2 heun6_full_i2 heun10_distilled_i2 euler12_distilled_i2 euler25_distilled"  # cheapest first
REFERENCE=${REFERENCE:-}
if [ -z "$REFERENCE" ]; then REFERENCE=$OUT/eval_reference; DEFAULT="reference $ALL"; else DEFAULT="$ALL"; fi
for name in ${VARIANTS:-$DEFAULT}; do
  [ -n "${PATCH[$name]:-}" ] || { log "unknown variant $name"; exit 2; }
  python - "$name" "${PATCH[$name]}" "$OUT/$name.yaml" <<'PY'
import json, sys, yaml
name, patch, out = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3]
cfg = yaml.safe_load(open("config/stage_a_inference.yaml"))
for key, value in patch.items():
    if isinstance(value, dict):
        cfg["sampler"][key].update(value)
    else:
        cfg["sampler"][key] = value
yaml.safe_dump(cfg, open(out, "w"))
PY
  physgen train ship --vae $STAGE/vae --flow ${FLOW:-$STAGE/flow} --out $OUT/stage_a_$name \
    --inference $OUT/$name.yaml --guidance-decoder ${GUIDE:-runs/guidance_decoder_next/model} \
    --version 0.0.0-study > /dev/null || exit 1
  physgen eval --config config/eval_ours.yaml --checkpoint $OUT/stage_a_$name \
    --out $OUT/eval_$name > $OUT/eval_$name.log 2>&1 || { log "eval $name failed"; exit 1; }
  physgen bench stage-a --checkpoint $OUT/stage_a_$name --repeats 1 > $OUT/bench_$name.json \
    2> $OUT/bench_$name.log || log "bench $name failed"
  log "$name done"
done
{
  echo "Reference: $REFERENCE (ours)"
  for name in $ALL reflow6_distilled_i2 reflow8_distilled_i3; do  # students only when named
    [ -f $OUT/eval_$name/records.json ] || continue
    echo "## $name ($(python -c "import json; b = json.load(open('$OUT/bench_$name.json')); print(round(b.get('gflop_per_run', float('nan')), 1), 'GFLOP')" 2>/dev/null))"
    physgen compare $REFERENCE $OUT/eval_$name
  done
} > $OUT/summary.md
log "done: $OUT/summary.md"
