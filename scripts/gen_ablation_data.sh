#!/usr/bin/env bash
# Every data set issue 29's ablation needs, regenerated from nothing (datasets/ does not always
# survive between sessions; every set is deterministic, so a lost one comes back byte for
# byte), in two halves that run at once, one per core; resumable (each set skips the shards it
# has). The training sets first (~50 min of both cores), then their latents, then the test set,
# then the validation sets (validation does not change a trained model: its batches have their
# own seed stream, and no checkpoint is chosen by it).
#   nohup scripts/gen_ablation_data.sh A > runs/gen_ablation_A.log 2>&1 &
#   nohup scripts/gen_ablation_data.sh B > runs/gen_ablation_B.log 2>&1 &
# ENCODE=loader: no latent sidecars (a variant trained with ENCODE=loader scripts/run_ablation.sh
# encodes in its loader). VAL=none: no validation sets.
# Measured 2026-12-23/25 (2-core AMD EPYC, AVX2): an object ~19 s alone, ~22-25 s with two
# processes on the two cores, ~35 s with three, procedural and KIT alike; ContactDB's largest
# (the 82 000-face piggy bank) 53 s with three; a latent shard ~25 s of a core. In all ~100 min
# of both cores with the latents, ~55 min without them and the validation sets.
set -eu
cd "$(dirname "$0")/.." && source .venv/bin/activate
export OMP_NUM_THREADS=1
G="nice -n 8 physgen data generate --kind grasp --compact --workers 1"
KIT="--mesh-folder ../shared/meshes/kit"
CDB="--mesh-folder ../shared/meshes/contactdb"
TRAIN="--grasps-per-object 8 --views 6 --seed 0"
VALSET="--grasps-per-object 2 --views 4 --seed 1"  # not VAL: that is the switch below
log() { echo "[gen_ablation_data $1 $(date +%H:%M:%S)] $2"; }
encode() {  # the latents of the sets named (training and validation alike), with the VAE of
  # the ablation's config; ~25 s a shard on one core, so each half encodes its own sets
  [ "${ENCODE:-sidecar}" = loader ] && return 0
  local train="" lat=""
  for s in "$@"; do train+="${train:+,}datasets/$s"; lat+="${lat:+,}datasets/$s.latents"; done
  nice -n 8 physgen train encode --config config/train_flow_ablation.yaml "data.train=[$train]" \
    "data.train_latents=[$lat]" 'data.val=[]' 'data.val_latents=[]'
}
validation() { [ "${VAL:-}" != none ]; }
case "${1:?A or B}" in
  A)
    log A "grasp_train_s6 shard 0 (75 objects)"
    $G --out datasets/grasp_train_s6 --objects 600 $TRAIN --shard 0/8
    log A "grasp_train_contactdb_s6, its even objects"
    $G --out datasets/grasp_train_contactdb_s6 --objects 39 $TRAIN $CDB --mesh-split train --shard 0/2
    log A "latents of grasp_train_s6, grasp_train_contactdb_s6 (B may still make some)"
    encode grasp_train_s6 grasp_train_contactdb_s6
    log A "grasp_test (float16 as generated, not compact)"
    nice -n 8 physgen data generate --kind grasp --split test --out datasets/grasp_test \
      --objects 24 --grasps-per-object 2 --views 24 --seed 0 --workers 1
    if validation; then
      log A "grasp_val and its latents"
      $G --split test --out datasets/grasp_val --objects 12 $VALSET
      encode grasp_val
    fi
    ;;
  B)
    log B "grasp_train_kit_s6 (113 objects)"
    $G --out datasets/grasp_train_kit_s6 --objects 113 $TRAIN $KIT --mesh-split train
    log B "grasp_train_contactdb_s6, its odd objects"
    $G --out datasets/grasp_train_contactdb_s6 --objects 39 $TRAIN $CDB --mesh-split train --shard 1/2
    log B "latents of grasp_train_kit_s6 (and of grasp_train_contactdb_s6's last shards)"
    encode grasp_train_kit_s6 grasp_train_contactdb_s6
    if validation; then
      log B "grasp_val_kit and its latents, grasp_val_contactdb (item 4's yardsticks)"
      $G --out datasets/grasp_val_kit --objects 13 $VALSET $KIT --mesh-split val
      encode grasp_val_kit
      $G --out datasets/grasp_val_contactdb --objects 4 $VALSET $CDB --mesh-split val
    fi
    ;;
  *) echo "usage: $0 A|B" >&2; exit 2 ;;
esac
log "$1" done
