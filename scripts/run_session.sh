#!/usr/bin/env bash
# Issue 14 in session-sized pieces. Generated data and runs do not always survive from one
# session to the next (six of the first seven sessions lost theirs), so a run that needs eight
# sessions of accumulated state never finishes. Each session instead:
#   1. makes part of the same deterministic grasp set (grasp_train_s6: 600 objects, here in
#      eighths of 75 objects, `--shard i/8`; whatever shards are still on disk are reused),
#      grasp_val (seed 1), and the test sets the evaluation needs;
#   2. finetunes the shipped flow model with the lifted stream added (zero-initialised, so the
#      starting point is exactly the shipped model; config/train_flow_finetune_lifted_warm.yaml)
#      on the grasp shards on disk, resuming its own run when it is still there;
#   3. and, once stopped, is evaluated against the shipped model (docs/DEVELOPING.md): shipping it
#      when it is better is what carries the run into the next session, through git.
# usage: SHARDS="0 1" nohup scripts/run_session.sh > runs/run_session.log 2>&1 &
#   SHARDS: the eighths of grasp_train_s6 to make this session (one generator per shard
#   while no trainer runs, then one); TRAIN_AFTER: objects on disk before training starts.
set -u
cd "$(dirname "$0")/.."; source .venv/bin/activate
export OMP_NUM_THREADS=1
SHARDS=${SHARDS:-"0 1"}
TRAIN_AFTER=${TRAIN_AFTER:-60}
CFG=config/train_flow_finetune_lifted_warm.yaml
G="physgen data generate --kind grasp --out datasets/grasp_train_s6 --objects 600 --grasps-per-object 8 --views 6 --seed 0 --compact --workers 1"
log() { echo "[run_session $(date +%H:%M:%S)] $*"; }
objects() { ls datasets/grasp_train_s6/shard_*.json 2>/dev/null | wc -l; }
mkdir -p runs

# 1. the validation set first (the trainer needs it), then the shards, one process each
physgen data generate --kind grasp --split test --out datasets/grasp_val --objects 12 \
  --grasps-per-object 2 --views 4 --seed 1 --workers 1 --compact >> runs/gen_val.log 2>&1
GENS=()
for s in $SHARDS; do
  old=$(pgrep -f -- "--out datasets/grasp_train_s6 .*--shard $s/8" | head -n 1)
  if [ -n "$old" ]; then GENS+=("$old"); continue; fi  # already running (a restarted script)
  nice -n 8 $G --shard "$s/8" >> "runs/gen_shard_$s.log" 2>&1 &
  GENS+=($!)
done
log "generators ${GENS[*]} on shards $SHARDS; objects on disk: $(objects)"
until [ "$(objects)" -ge "$TRAIN_AFTER" ]; do
  alive=0; for p in "${GENS[@]}"; do kill -0 "$p" 2>/dev/null && alive=1; done
  [ $alive = 1 ] || break
  sleep 30
done
# the test set of the evaluation, once (12 min of a core; deterministic, pinned by digest)
[ -f datasets/grasp_test/dataset.json ] || (nice -n 8 physgen data generate --kind grasp \
  --split test --out datasets/grasp_test --objects 24 --grasps-per-object 2 --views 24 \
  --seed 0 --workers 1 >> runs/gen_test.log 2>&1 &)

# 2. the trainer sees the shards on disk when it starts: the new shards are encoded (18 s a
#    shard) while the generators go on, then the generators pause for the catch-up encode of
#    the few made meanwhile and until the trainer has indexed its data (a shard without
#    latents would stop it); the trainer is restarted (it saves on SIGTERM) each time
#    RESTART_EVERY more objects exist, so the data it sees keeps growing
RESTART_EVERY=${RESTART_EVERY:-60}
latents() { ls datasets/grasp_train_s6.latents/shard_*.json 2>/dev/null | wc -l; }
while :; do
  # encode until only a few shards are left for the catch-up (each pass lists the shards
  # that exist when it starts)
  until [ $(( $(objects) - $(latents) )) -le 3 ]; do
    physgen train encode --config $CFG >> runs/encode_warm.log 2>&1 || { log "encode failed"; exit 1; }
  done
  pkill -STOP -f "physgen data generate --kind grasp --out datasets/grasp_train_s6" || true
  sleep 2
  physgen train encode --config $CFG >> runs/encode_warm.log 2>&1 || {
    pkill -CONT -f "physgen data generate" || true; log "encode failed"; exit 1; }
  seen=$(objects)
  tlog=runs/train_warm_$(date +%H%M%S).log
  nice -n 5 physgen train flow --config $CFG > "$tlog" 2>&1 &
  TRAIN=$!
  until grep -q "train:" "$tlog" 2>/dev/null || ! kill -0 $TRAIN 2>/dev/null; do sleep 5; done
  pkill -CONT -f "physgen data generate --kind grasp --out datasets/grasp_train_s6" || true
  log "trainer $TRAIN on $seen objects (log $tlog)"
  restarting=0
  while kill -0 $TRAIN 2>/dev/null; do
    sleep 60
    # keep the latents current while the trainer runs (a restart that had to encode 62
    # shards first once left the trainer idle ~15 min), so a restart only waits for
    # the last few; the trainer reads only what it indexed at its start
    if [ $restarting = 0 ] && [ $(( $(objects) - $(latents) )) -ge 10 ]; then
      physgen train encode --config $CFG >> runs/encode_warm.log 2>&1 || log "encode failed"
    fi
    # restart on RESTART_EVERY more objects, or once the generators are done and made
    # anything the trainer has not seen (otherwise a shard's last objects, 15 once, wait for
    # the next session)
    gens_alive=0; for p in "${GENS[@]}"; do kill -0 "$p" 2>/dev/null && gens_alive=1; done
    if [ $restarting = 0 ] && { [ "$(objects)" -ge $((seen + RESTART_EVERY)) ] ||
        { [ $gens_alive = 0 ] && [ "$(objects)" -gt "$seen" ]; }; }; then
      log "$(objects) objects: restarting the trainer on them"
      kill -TERM $TRAIN; restarting=1
    fi
  done
  wait $TRAIN; rc=$?
  [ $restarting = 1 ] && continue
  log "trainer exited $rc"; exit $rc
done
