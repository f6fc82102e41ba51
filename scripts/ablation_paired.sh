#!/usr/bin/env bash
# docs/results/ablation/paired.md from an evaluation folder of config/eval_ablation.yaml:
# every pair issue 29's table reads (the trained variants' order vision_only → no_touch →
# full, each against the baseline and their start, the inference-time drops of the shipped
# model; the two variants trained with the contact-anchored depth prior, *_contact_anchor,
# beside and against their retrained namesakes), each only where both methods have records,
# then the vision-only → no-touch → full steps by the taxels in contact
# (scripts/paired_by_contacts.py).
#   scripts/ablation_paired.sh runs/eval_ablation > docs/results/ablation/paired.md
set -eu
cd "$(dirname "$0")/.." && source .venv/bin/activate
R=${1:?evaluation folder}
have=$(python -c "import json,sys; print(' '.join(sorted({r['method'] for r in \
json.load(open(sys.argv[1] + '/records.json'))})))" "$R")
pairs=("vision_only no_touch" "no_touch full" "vision_only full" "paper full"
       "baseline vision_only" "baseline no_touch" "baseline full" "baseline paper"
       "teacher_091 full" "ours full"
       "vision_only_contact_anchor no_touch_contact_anchor" "no_touch_contact_anchor full"
       "vision_only_contact_anchor full" "baseline vision_only_contact_anchor"
       "no_touch_contact_anchor no_touch" "vision_only_contact_anchor vision_only"
       "ours_vision_only ours_no_touch" "ours_no_touch ours" "ours_no_hand ours" "teacher_091 ours")
has() { [[ " $have " == *" $1 "* ]]; }
echo "# Issue 29's ablation, paired per view (the 40 clean views of config/eval_ablation.yaml)"
echo
echo "Made with \`scripts/ablation_paired.sh $R\` (methods with records: $have):"
echo
for p in "${pairs[@]}"; do
  set -- $p
  if has "$1" && has "$2"; then
    echo "    physgen compare $R:$1 $R:$2"
  fi
done
for p in "ours_no_touch ours" "vision_only no_touch" "no_touch full" \
         "vision_only_contact_anchor no_touch_contact_anchor" "no_touch_contact_anchor full"; do
  set -- $p
  if has "$1" && has "$2"; then
    echo "    python scripts/paired_by_contacts.py $R:$1 $R:$2"
  fi
done
echo
for p in "${pairs[@]}"; do
  set -- $p
  if has "$1" && has "$2"; then physgen compare "$R:$1" "$R:$2"; echo; fi
done
for p in "ours_no_touch ours" "vision_only no_touch" "no_touch full" \
         "vision_only_contact_anchor no_touch_contact_anchor" "no_touch_contact_anchor full"; do
  set -- $p
  if has "$1" && has "$2"; then python scripts/paired_by_contacts.py "$R:$1" "$R:$2"; echo; fi
done
