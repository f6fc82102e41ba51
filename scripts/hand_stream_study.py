"""Issue 29's "what the figures say" when the vision-only → no-touch step is within the noise:
how much each trained model reads its hand stream. For the views an evaluation scored, the
flow-matching loss of each Stage A folder's model (x_t of the view's own latent, fixed noise,
t in {0.2, 0.5, 0.8}) with the view's own hand latent and touch, with another view's (the
next scored view's: a wrong hand at the same pose budget), and with no hand stream at all
(``hand_latent=None``). A model that learned to read the hand loses more with the wrong
hand than the eval's per-view differences; one that did not is the same function as its
vision-only sibling. Also the velocity gap between two folders' models on the same inputs
(the first folder against each other), relative to the first's velocity. Each model gets the
lifted evidence of what it reads (``FlowExamples(touch=...)``: a model without touch its depth
prior at the fingertips); ``--contact-anchor-all`` anchors every model's at the contacts, as
the variants trained before that fix were (how ``docs/results/ablation/hand_stream_study.md``
was made).

    python scripts/hand_stream_study.py datasets/grasp_test docs/results/ablation/records.json \
        runs/stage_a_ablation_vision_only runs/stage_a_ablation_no_touch physgen_ros/weights/stage_a

Diagnostic only: it changes no model and chooses no setting.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from physgen_ros.models.checkpoint import load_checkpoint
from physgen_ros.models.flow_matching import interpolate, velocity_target
from physgen_ros.train.flow_data import FlowExamples
from physgen_ros.train.loader_latents import SampleEncoder

TIMES = (0.2, 0.5, 0.8)


def scored_samples(records: str | Path, method: str) -> list[int]:
    """The sample indices an evaluation scored for ``method`` (clean, one view), in order."""
    rows = json.loads(Path(records).read_text())
    return sorted({r["sample"] for r in rows
                   if r["method"] == method and r["noise"] is None and r["views"] == 1})


def condition(model, ex: dict, hand: dict | None) -> object:
    """``model``'s condition of example ``ex`` with ``hand``'s hand latent and touch (None: no
    hand stream)."""
    one = {k: v[None] for k, v in ex.items()}
    return model.encode(
        image=one["image"], object_mask=one["object_mask"], hand_mask=one["hand_mask"],
        hand_latent=None if hand is None else hand["hand_latent"][None],
        touch=None if hand is None else hand["touch"][None],
        lifted=one.get("lifted") if model.lifted_encoder is not None else None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", help="the dataset folder the evaluation read")
    ap.add_argument("records", help="its records.json")
    ap.add_argument("folders", nargs="+", help="Stage A folders (flow/ and vae/ inside)")
    ap.add_argument("--method", default="ours", help="whose scored views to use")
    ap.add_argument("--limit", type=int, default=40)
    ap.add_argument("--contact-anchor-all", action="store_true",
                    help="every model's depth prior at the contacts (the pre-fix variants)")
    args = ap.parse_args()
    torch.manual_seed(0)
    models = {f: load_checkpoint(Path(f) / "flow", expected_kind="flow_transformer")[0].eval()
              for f in args.folders}
    vae = load_checkpoint(Path(args.folders[0]) / "vae", expected_kind="structure_vae")[0]
    first = models[args.folders[0]]
    encoder = SampleEncoder(vae, "fp32")
    samples = scored_samples(args.records, args.method)[: args.limit]
    reads = {f: args.contact_anchor_all or m.cfg.hand.reads_touch for f, m in models.items()}
    exs = {}  # reads touch → the examples (only the settings some model needs)
    for touch in set(reads.values()):
        examples = FlowExamples(
            [args.data], [], {}, "finetune", vae.cfg.resolution, first.cfg.image.canvas,
            hand_sdf=False, lifted=True, lifted_depth_prior=True, encoder=encoder, touch=touch)
        exs[touch] = [examples.example(0, i) for i in samples]
    g = torch.Generator().manual_seed(1)
    any_ex = next(iter(exs.values()))  # the latents do not depend on touch
    eps = [torch.randn(any_ex[0]["x0"].shape, generator=g) for _ in samples]
    out = {f: {"own": [], "other": [], "none": [], "gap": []} for f in args.folders}
    with torch.no_grad():
        for k in range(len(samples)):
            x0 = any_ex[k]["x0"]
            target = velocity_target(x0, eps[k])[None]
            for t in TIMES:
                x_t = interpolate(x0, eps[k], t)[None]
                tt = torch.full((1,), t)
                ref = None
                for f, m in models.items():
                    mine = exs[reads[f]]
                    ex, other = mine[k], mine[(k + 1) % len(mine)]
                    if m.lifted_encoder is not None and m.cfg.lifted_in_channels != 5:
                        raise ValueError(f"{f}: the study feeds 5-channel lifted evidence")
                    v = {name: m(x_t, tt, condition(m, ex, hand))
                         for name, hand in (("own", ex), ("other", other), ("none", None))}
                    for name in ("own", "other", "none"):
                        out[f][name].append(float(((v[name] - target) ** 2).mean()))
                    if ref is None:
                        ref = v["own"]
                    out[f]["gap"].append(float((v["own"] - ref).norm() / ref.norm()))
    n = len(samples) * len(TIMES)
    print(f"{len(samples)} views of {args.data} ({args.method}'s scored views), t in {TIMES}: "
          f"flow-matching loss (mean over {n}) with the view's own hand and touch, another "
          "view's, none; velocity gap to the first folder's model\n")
    print("| model | own hand | another view's | no hand stream | other − own (± 95 %) | "
          "gap to first |")
    print("|---|---|---|---|---|---|")
    for f, r in out.items():
        d = torch.tensor(r["other"]) - torch.tensor(r["own"])
        half = 1.96 * float(d.std()) / n ** 0.5
        mean = {k: sum(v) / len(v) for k, v in r.items()}
        print(f"| {f} | {mean['own']:.5f} | {mean['other']:.5f} | {mean['none']:.5f} | "
              f"{float(d.mean()):+.5f} ± {half:.5f} | {mean['gap']:.4f} |")


if __name__ == "__main__":
    main()
