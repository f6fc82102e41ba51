#!/usr/bin/env bash
# The teacher flow model (issue 15): the shipped flow model (physgen_ros/weights/stage_a/flow)
# is the reflow *student*; the 25-step CFG-2 model it was distilled from (the weights shipped
# before it) is the teacher that issue 14's finetuning pieces go on training and that makes
# the next student's pairs. It is not shipped (the package stays one model); git keeps it at
# commit 6a5ce11. This puts it at runs/teacher_flow (a checkpoint folder: config.json +
# model.safetensors) unless it is there already.
#   scripts/teacher_flow.sh        # then: init_from / --flow runs/teacher_flow
set -eu
cd "$(dirname "$0")/.."
OUT=runs/teacher_flow
COMMIT=${TEACHER_COMMIT:-6a5ce11}
if [ -f $OUT/model.safetensors ] && [ -f $OUT/config.json ]; then exit 0; fi
mkdir -p $OUT.tmp
for f in config.json model.safetensors; do
  git show "$COMMIT:physgen_ros/weights/stage_a/flow/$f" > $OUT.tmp/$f
done
rm -rf $OUT && mv $OUT.tmp $OUT
echo "teacher flow model of commit $COMMIT in $OUT"
