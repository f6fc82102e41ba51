#!/usr/bin/env bash
# Issue 14's 10x data queue; resumable: complete shards are skipped on a rerun.
# usage: nice -n 5 scripts/gen_10x_data.sh A &  nice -n 8 scripts/gen_10x_data.sh B &   (one process per core)
#   A: the seed-1 validation sets, pretraining shards k%2==0, grasp shards k%2==0
#   B: pretraining shards k%2==1, grasp shards k%2==1
#   seq: everything A and B make, one after the other on one core (pretraining first, so the
#        trainer's next restart sees the whole pretraining set; leaves the other core to it)
# The datasets are deterministic for their seed: a fresh machine makes the same bytes.
set -e
cd "$(dirname "$0")/.."; source .venv/bin/activate
export OMP_NUM_THREADS=1
P="physgen data generate --kind pretrain --out datasets/pretrain_train_s6 --objects 2400 --views 4 --seed 0 --compact --workers 1"
G="physgen data generate --kind grasp --out datasets/grasp_train_s6 --objects 600 --grasps-per-object 8 --views 6 --seed 0 --compact --workers 1"
if [ "$1" = seq ]; then
  $P --shard 0/2
  $P --shard 1/2
  # the latents of the last pretraining shards, on this core: the trainer's restart on the
  # complete set (run_10x.sh) then has nothing left to encode (resumable, skips done shards)
  physgen train encode --config config/train_flow_pretrain_lifted.yaml \
    >> runs/encode_pretrain_lifted.log 2>&1
  physgen data generate --kind grasp --split test --out datasets/grasp_val --objects 12 \
    --grasps-per-object 2 --views 4 --seed 1 --workers 1 --compact
  $G --shard 0/2
  $G --shard 1/2
elif [ "$1" = A ]; then
  physgen data generate --kind pretrain --split test --out datasets/pretrain_val --objects 20 \
    --views 2 --seed 1 --workers 1 --compact
  $P --shard 0/2
  physgen data generate --kind grasp --split test --out datasets/grasp_val --objects 12 \
    --grasps-per-object 2 --views 4 --seed 1 --workers 1 --compact
  $G --shard 0/2
else
  $P --shard 1/2
  $G --shard 1/2
fi
