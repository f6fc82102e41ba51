#!/bin/bash
# The grasp sets with 6 views a grasp that the fused-evidence finetuning reads (issues 28, 29):
# the KIT and ContactDB nine tenths (../shared/meshes, read in place, never copied), their
# held-out tenths (the real-shape yardsticks). One core, nice 19; resumable (each set skips the
# shards it has):  nohup scripts/gen_real_shapes.sh &
# It adds no procedural shards: issue 29's variants must all see the same data
# (scripts/run_ablation.sh checks it); grow grasp_train_s6 only after they ran
# (physgen data generate ... --shard 1/8, docs/DEVELOPING.md "The sets").
cd "$(dirname "$0")/.." && source .venv/bin/activate
export OMP_NUM_THREADS=1
G="nice -n 19 physgen data generate --kind grasp --compact --workers 1"
$G --out datasets/grasp_val_kit --objects 13 --grasps-per-object 2 --views 4 --seed 1 \
  --mesh-folder ../shared/meshes/kit --mesh-split val >> runs/gen_val_kit.log 2>&1
$G --out datasets/grasp_val_contactdb --objects 4 --grasps-per-object 2 --views 4 --seed 1 \
  --mesh-folder ../shared/meshes/contactdb --mesh-split val >> runs/gen_val_contactdb.log 2>&1
$G --out datasets/grasp_train_kit_s6 --objects 113 --grasps-per-object 8 --views 6 --seed 0 \
  --mesh-folder ../shared/meshes/kit --mesh-split train >> runs/gen_kit.log 2>&1
# ContactDB meshes are large (up to 82 000 faces): ~5 min an object on a shared core
$G --out datasets/grasp_train_contactdb_s6 --objects 39 --grasps-per-object 8 --views 6 --seed 0 \
  --mesh-folder ../shared/meshes/contactdb --mesh-split train >> runs/gen_contactdb.log 2>&1
