#!/usr/bin/env bash
# End of a session's run (issue 14; docs/DEVELOPING.md, "Shipping"): the candidate against
# the teacher. The shipped flow model is the reflow student; a finetuning candidate is a
# new *teacher* (CFG 2, 25 steps), so it is compared with the teacher it started from
# (runs/teacher_flow, scripts/teacher_flow.sh; its Stage A folder runs/stage_a_teacher), and
# shipping it means a new student (docs/DEVELOPING.md, "The teacher and the reflow student").
# usage: scripts/eval_candidate.sh [FLOW_RUN]   (default runs/flow_finetune_lifted_warm)
#   1. stops the trainer (SIGTERM: it saves the step in flight and exports its EMA weights);
#   2. assembles the candidate Stage A folder runs/stage_a_candidate (the shipped VAE and
#      inference defaults, the run's flow model);
#   3. the yardstick: both flow models' held-out terms on the run's validation set;
#   4. both through the full preset's 40 clean views (ours, ours without guidance, baseline),
#      two --shard processes each; the shipped model's run is reused if it is complete;
#   5. the paired tables: candidate against shipped, and each against the baseline.
# Everything lands in runs/; the decision to ship is made by hand from runs/candidate.md.
# SHIPPED_OURS: the run whose `ours` records are the shipped model's under the shipped
# inference defaults, when only those were rerun (e.g. the guidance re-tune on the lifted
# model, runs/guidance9/eval_ni30_early); default runs/eval_shipped.
set -u
cd "$(dirname "$0")/.."; source .venv/bin/activate
RUN=${1:-runs/flow_finetune_lifted_warm}
SHIPPED_OURS=${SHIPPED_OURS:-runs/eval_shipped}
CFG=config/train_flow_finetune_lifted_warm.yaml
SHIPPED=physgen_ros/weights/stage_a
export OMP_NUM_THREADS=1
log() { echo "[eval_candidate $(date +%H:%M:%S)] $*"; }

pkill -TERM -f "run_session.sh" || true
pkill -TERM -f "physgen data generate --kind grasp --out datasets/grasp_train_s6" || true
if pgrep -f "physgen train flow --config $CFG" > /dev/null; then
  pkill -TERM -f "physgen train flow --config $CFG"
  while pgrep -f "physgen train flow --config $CFG" > /dev/null; do sleep 2; done
fi
log "trainer stopped: $(tail -n 1 "$RUN/log.jsonl" | cut -c1-200)"
rm -rf runs/stage_a_candidate
# the shipped distilled guidance decoder goes along (GUIDE: another one), so an inference
# default of guidance.decoder: distilled finds it
GUIDE=${GUIDE:-$SHIPPED/guidance_decoder}
physgen train ship --vae $SHIPPED/vae --flow "$RUN/model" --out runs/stage_a_candidate \
  --inference config/stage_a_inference.yaml ${GUIDE:+--guidance-decoder "$GUIDE"} \
  --version 0.0.0-candidate > runs/ship_candidate.log 2>&1 || {
  log "ship failed: runs/ship_candidate.log"; exit 1; }

scripts/teacher_flow.sh || { log "no teacher flow model"; exit 1; }
TEACHER=runs/stage_a_teacher
[ -f $TEACHER/stage_a.json ] || physgen train ship --vae $SHIPPED/vae --flow runs/teacher_flow \
  --out $TEACHER --inference config/stage_a_inference.yaml --guidance-decoder "$GUIDE" \
  --version 0.9.1 > runs/ship_teacher.log 2>&1 || { log "ship failed: runs/ship_teacher.log"; exit 1; }
for who in shipped candidate; do  # "shipped": the teacher (above)
  flow=runs/teacher_flow; [ $who = candidate ] && flow=runs/stage_a_candidate/flow
  physgen train flow-val --config $CFG --flow $flow > runs/flow_val_$who.json 2> runs/flow_val_$who.log &
done
wait
log "yardstick: shipped $(cat runs/flow_val_shipped.json) candidate $(cat runs/flow_val_candidate.json)"

evaluate() {  # $1: out folder, $2: Stage A folder
  physgen eval --config config/eval_full.yaml --no-noise --checkpoint "$2" --out "$1" --shard 0/2 \
    > "$1.shard0.log" 2>&1 &
  physgen eval --config config/eval_full.yaml --no-noise --checkpoint "$2" --out "$1" --shard 1/2 \
    > "$1.shard1.log" 2>&1
  wait
  physgen eval --config config/eval_full.yaml --no-noise --checkpoint "$2" --out "$1" > "$1.log" 2>&1
}
[ -f runs/eval_shipped/records.json ] || evaluate runs/eval_shipped $TEACHER  # the teacher's
evaluate runs/eval_candidate runs/stage_a_candidate
{
  physgen compare $SHIPPED_OURS:ours runs/eval_candidate:ours
  physgen compare runs/eval_shipped:ours_no_guidance runs/eval_candidate:ours_no_guidance
  physgen compare runs/eval_candidate:baseline runs/eval_candidate:ours
  physgen compare runs/eval_candidate:baseline runs/eval_candidate:ours_no_guidance
} > runs/candidate.md
log "done: runs/candidate.md"
