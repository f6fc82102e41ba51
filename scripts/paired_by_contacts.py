"""Issue 29's "what the figures say" when a touch step is within the noise: two evaluation
runs paired per view (``physgen compare``), with the views grouped by how much of the hand
touches the object in them instead of by occlusion bin: the taxels in contact (the view's
``contact_taxels``), in thirds of the run's views. (Every grasp of the data engine touches
with all four sensorised fingertips, so the count of touching fingertips says nothing: 4 in
all 40 test views.) Touch can only matter where there is touch: a step within the noise
over all views may hold where many taxels touch.

    python scripts/paired_by_contacts.py runs/eval_ablation:no_touch runs/eval_ablation:full
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from physgen_ros.data.storage import ShardedDataset
from physgen_ros.eval.compare import load_records, paired, table


def thirds(counts: dict[int, int]) -> dict[int, str]:
    """Each sample's third of the taxel counts, named by its range ("18-30 taxels")."""
    order = sorted(counts, key=lambda i: (counts[i], i))
    out = {}
    for k in range(3):
        part = order[k * len(order) // 3:(k + 1) * len(order) // 3]
        if part:
            name = f"{counts[part[0]]}-{counts[part[-1]]} taxels"
            out.update({i: name for i in part})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", help="RUN:METHOD")
    ap.add_argument("b", help="RUN:METHOD")
    ap.add_argument("--out", help="also write the paired figures as JSON here")
    args = ap.parse_args()
    (run_a, m_a), (run_b, m_b) = (x.rsplit(":", 1) for x in (args.a, args.b))
    meta = json.loads((Path(run_a) / "meta.json").read_text())
    ds = ShardedDataset(meta["config"]["test"])
    samples = {r["sample"] for r in load_records(run_a)}
    groups = thirds({i: len(ds.metadata(i).get("contact_taxels", [])) for i in samples})

    def regroup(records: list[dict]) -> list[dict]:  # the contact group in the bin's place
        return [{**r, "bin": groups[r["sample"]]} for r in records if r["sample"] in groups]

    result = paired(regroup(load_records(run_a)), m_a, regroup(load_records(run_b)), m_b)
    print(table(result, args.a, args.b))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
