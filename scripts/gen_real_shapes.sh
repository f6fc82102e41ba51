#!/bin/bash
# Resumable: each set skips the shards it already has. Background: nohup scripts/gen_real_shapes.sh &
# the real-shape validation sets (held-out tenths), then the ContactDB nine tenths, then shard 1
cd /work/main && source .venv/bin/activate
export OMP_NUM_THREADS=1
G="nice -n 19 physgen data generate --kind grasp --compact --workers 1"
$G --out datasets/grasp_val_kit --objects 13 --grasps-per-object 2 --views 4 --seed 1 \
  --mesh-folder ../shared/meshes/kit --mesh-split val > runs/gen_val_kit.log 2>&1
$G --out datasets/grasp_val_contactdb --objects 4 --grasps-per-object 2 --views 4 --seed 1 \
  --mesh-folder ../shared/meshes/contactdb --mesh-split val > runs/gen_val_contactdb.log 2>&1
$G --out datasets/grasp_train_contactdb_s6 --objects 39 --grasps-per-object 8 --views 6 --seed 0 \
  --mesh-folder ../shared/meshes/contactdb --mesh-split train > runs/gen_contactdb.log 2>&1
$G --out datasets/grasp_train_s6 --objects 600 --grasps-per-object 8 --views 6 --seed 0 \
  --shard 1/8 > runs/gen_shard_1.log 2>&1
