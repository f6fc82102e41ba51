#!/usr/bin/env bash
# Issue 15's few-step student as one resumable command (train/reflow.py):
#   [PARTS=2] nohup scripts/run_reflow.sh > runs/run_reflow.log 2>&1 &
# 1. the latents of the finetuning set (skips what exists), 2. the shipped flow model's
# (noise, sample) pairs for VIEWS views of each grasp_train_s6 object (resumable, ~3 s a pair
# on one core), 3. the student (config/train_flow_reflow.yaml, init_from the shipped flow;
# resumes; a SIGTERM saves the step in flight). Then ship the student with
# config/stage_a_inference_reflow.yaml into a folder of its own and pair it on the 40 views
# (docs/DEVELOPING.md, "The teacher and the reflow student"). Pairs belong to one teacher:
# a newly shipped flow model makes `reflow-pairs` refuse the old folder (move it away, or
# name another in the config).
set -u
cd "$(dirname "$0")/.."; source .venv/bin/activate
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
CFG=config/train_flow_reflow.yaml
VIEWS=${VIEWS:-8}
log() { echo "[run_reflow $(date +%H:%M:%S)] $*"; }
scripts/teacher_flow.sh || { log "no teacher flow model"; exit 1; }  # runs/teacher_flow
physgen train encode --config $CFG >> runs/encode_reflow.log 2>&1 || { log "encode failed"; exit 1; }
# PARTS=n: n pair processes (one a core; the pairs are the longest wait), source shards split
# by number mod n
PARTS=${PARTS:-1}
log "pairs: $VIEWS views an object, $PARTS processes"
pids=()
for ((i = 0; i < PARTS; i++)); do
  nice -n 5 physgen train reflow-pairs --config $CFG --flow runs/teacher_flow \
    --inference config/stage_a_inference.yaml --views-per-shard "$VIEWS" --part "$i/$PARTS" \
    >> "runs/reflow_pairs.$i.log" 2>&1 &
  pids+=($!)
done
for pid in "${pids[@]}"; do
  wait "$pid" || { log "reflow-pairs failed: runs/reflow_pairs.*.log"; exit 1; }
done
log "student"
nice -n 5 physgen train flow --config $CFG > "runs/train_reflow_$(date +%H%M%S).log" 2>&1
log "student exited $?"
