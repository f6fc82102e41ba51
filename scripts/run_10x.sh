#!/usr/bin/env bash
# Issue 14's whole 10x run, as one resumable command. At every session start:
#   nohup scripts/run_10x.sh > runs/run_10x.log 2>&1 &
# Every stage skips what is done, so rerunning it after a kill continues where it stopped:
# 1. the data on one core (gen_10x_data.sh seq, nice 8): the pretraining set, grasp_val, the
#    grasp set;
# 2. pretraining on the other core (train_lifted_pretrain.sh, nice 5). The trainer sees the
#    shards that existed when it started, so once the pretraining set is complete and
#    encoded (the generator encodes the last shards) it is stopped (SIGTERM: it saves the
#    step in flight) and started again on all of it;
# 3. once the grasp set is complete and pretraining has finished: the grasp latents, then
#    finetuning (config/train_flow_finetune_lifted.yaml, resumes from its out folder);
# 4. the Stage A folder runs/stage_a_lifted (not yet the shipped one: that follows the
#    guidance re-tune and the evaluation, docs/DEVELOPING.md).
# A trainer stopped by a signal exits 143 (train/trainer.py, StopOnSignal): not finished.
set -u
cd "$(dirname "$0")/.."; source .venv/bin/activate
export OMP_NUM_THREADS=1
PRE=config/train_flow_pretrain_lifted.yaml
FINE=config/train_flow_finetune_lifted.yaml
PRETRAIN_OBJECTS=2400

pretrain_shards() { ls datasets/pretrain_train_s6/shard_*.json 2>/dev/null | wc -l; }
pretrain_latents() { ls datasets/pretrain_train_s6.latents/shard_*.json 2>/dev/null | wc -l; }
# complete: every pretraining shard made and encoded (the generator encodes the last ones)
pretrain_ready() {
  [ "$(pretrain_shards)" -ge $PRETRAIN_OBJECTS ] && [ "$(pretrain_latents)" -ge $PRETRAIN_OBJECTS ]
}
log() { echo "[run_10x $(date +%H:%M:%S)] $*"; }

nice -n 8 scripts/gen_10x_data.sh seq >> runs/gen_seq.log 2>&1 &
GEN=$!
log "data generator pid $GEN; pretraining shards: $(pretrain_shards)"

# 2. pretraining; restarted when its set becomes complete, and at two threads once the
#    generator has finished (both cores are then the trainer's)
while :; do
  complete=0; threads=1
  pretrain_ready && complete=1
  kill -0 $GEN 2>/dev/null || threads=2
  OMP_NUM_THREADS=$threads nice -n 5 scripts/train_lifted_pretrain.sh >> runs/train_sh.log 2>&1 &
  TRAIN=$!
  log "pretraining (script pid $TRAIN, $threads thread(s)), set complete: $complete"
  restarting=0
  while kill -0 $TRAIN 2>/dev/null; do
    sleep 60
    [ $restarting = 1 ] && continue
    why=""
    [ $complete = 0 ] && pretrain_ready && why="the set is complete"
    [ $threads = 1 ] && ! kill -0 $GEN 2>/dev/null && why="the generator has finished"
    if [ -n "$why" ]; then
      log "$why: restarting the trainer (it saves on SIGTERM)"
      pkill -TERM -f "physgen train flow --config $PRE" || true
      restarting=1
    fi
  done
  wait $TRAIN; rc=$?
  log "pretraining script exited $rc"
  [ $rc = 0 ] && break
  [ $restarting = 1 ] || { log "pretraining failed: see runs/train_pretrain_lifted.log"; exit $rc; }
done

# 3. finetuning, once the grasp set is complete
log "waiting for the data generator (grasp set)"
wait $GEN || { log "the data generator failed: see runs/gen_seq.log"; exit 1; }
physgen train encode --config $FINE > runs/encode_finetune_lifted.log 2>&1 || {
  log "encoding the grasp latents failed"; exit 1; }
OMP_NUM_THREADS=2 nice -n 5 physgen train flow --config $FINE > runs/train_finetune_lifted.log 2>&1
rc=$?
[ $rc = 0 ] || { log "finetuning exited $rc"; exit $rc; }

# 4. the Stage A folder
physgen train ship --vae physgen_ros/weights/stage_a/vae --flow runs/flow_finetune_lifted/model \
  --out runs/stage_a_lifted --inference config/stage_a_inference.yaml --version 0.0.0-lifted
log "done: runs/stage_a_lifted"
