#!/usr/bin/env bash
# The lifted pretraining run of issue 14's 10x plan. Resumable: rerun the same command.
# 1. encodes the latents of every pretraining shard that exists (resumable);
# 2. while the data generators are paused (SIGSTOP; the dataset must not grow between the last
#    encode and the trainer indexing it), encodes the last new shards and starts the trainer,
#    which resumes from runs/flow_pretrain_lifted/train_state.pt;
# 3. lets the generators go on once the trainer has indexed its data.
# Shards generated later are picked up by the next run of this script.
set -e
cd "$(dirname "$0")/.."; source .venv/bin/activate
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}   # run_10x.sh passes 2 once the data is done
CFG=config/train_flow_pretrain_lifted.yaml
physgen train encode --config $CFG > runs/encode_pretrain_lifted.log 2>&1
trap 'pkill -CONT -f "physgen data generate" || true' EXIT
pkill -STOP -f "physgen data generate" || true
sleep 2
physgen train encode --config $CFG >> runs/encode_pretrain_lifted.log 2>&1
physgen train flow --config $CFG > runs/train_pretrain_lifted.log 2>&1 &
TRAIN=$!
until grep -q "train:" runs/train_pretrain_lifted.log 2>/dev/null || ! kill -0 $TRAIN 2>/dev/null; do sleep 5; done
pkill -CONT -f "physgen data generate" || true
wait $TRAIN
