"""``physgen train vae | encode | flow | flow-val | reflow-pairs | distill | ship | vae-iou``:
training and shipping.
"""

from __future__ import annotations

import argparse
import json


def _cmd_train(args: argparse.Namespace) -> int:
    if args.what == "ship":
        from physgen_ros.train.config import read_config_file
        from physgen_ros.train.ship import assemble_stage_a

        if not (args.vae and args.flow and args.out and args.version):
            raise ValueError("physgen train ship needs --vae, --flow, --out and --version")
        inference = read_config_file(args.inference) if args.inference else None
        result = assemble_stage_a(args.vae, args.flow, args.out, inference=inference,
                                  guidance_decoder=args.guidance_decoder, version=args.version)
        print(json.dumps({"out": args.out, "hand": result["hand"], "version": args.version}))
        return 0
    if args.what == "vae-iou":
        from physgen_ros.train.vae_report import main as vae_iou

        if not args.vae:
            raise ValueError("physgen train vae-iou needs --vae")
        print(json.dumps(vae_iou(args.vae, args.sets, args.n, args.out), indent=1))
        return 0
    if not args.config:
        raise ValueError(f"physgen train {args.what} needs --config")
    if args.what == "vae":
        from physgen_ros.train.vae import load_vae_config
        from physgen_ros.train.vae import main as train_vae

        result = train_vae(load_vae_config(args.config, args.overrides))
    elif args.what == "distill":
        from physgen_ros.train.distill import load_distill_config
        from physgen_ros.train.distill import main as train_distill

        result = train_distill(load_distill_config(args.config, args.overrides))
    else:
        from physgen_ros.train.flow import encode_main
        from physgen_ros.train.flow import main as train_flow
        from physgen_ros.train.flow_config import load_flow_config

        cfg = load_flow_config(args.config, args.overrides)
        if args.what == "reflow-pairs":
            from physgen_ros.inference.sampler_config import SamplerConfig
            from physgen_ros.train.config import read_config_file
            from physgen_ros.train.reflow import pairs_main

            if not args.flow:
                raise ValueError("physgen train reflow-pairs needs --flow (the teacher)")
            sampler = SamplerConfig()
            if args.inference:
                sampler = SamplerConfig.from_dict(read_config_file(args.inference)["sampler"])
            i, n = (int(v) for v in args.part.split("/"))
            print(json.dumps(pairs_main(cfg, args.flow, sampler, args.views_per_shard,
                                        part=(i, n))))
            return 0
        if args.what == "flow-val":
            from physgen_ros.train.flow import validate_checkpoint

            if not args.flow:
                raise ValueError("physgen train flow-val needs --flow (a flow checkpoint folder)")
            validate_checkpoint(cfg, args.flow)
            return 0
        result = encode_main(cfg) if args.what == "encode" else train_flow(cfg)
    print(json.dumps(result))
    # A run stopped by a signal saved its state but did not finish: a script that chains
    # runs must not take it for done (128 + the signal, the shell's convention).
    stopped = result.get("stopped_by") if isinstance(result, dict) else None
    return 130 if stopped == "SIGINT" else 143 if stopped else 0


def add_train(sub: argparse._SubParsersAction) -> None:
    """``physgen train``."""
    train = sub.add_parser("train", help="train a model (resumes from its out folder)")
    train.add_argument(
        "what",
        choices=("vae", "encode", "flow", "flow-val", "reflow-pairs", "distill", "ship",
                 "vae-iou"),
        help="vae; encode (pre-encode a flow config's datasets to latents); flow; flow-val "
        "(a --flow checkpoint's held-out terms on the config's validation set, as the run "
        "logs them); reflow-pairs (the --flow teacher's (noise, sample) pairs for a flow config's "
        "data.train_pairs, sampled with --inference's sampler: train/reflow.py); distill (a small "
        "decoder for the guidance's gradients, trained to imitate "
        "the VAE's); ship (assemble a Stage A folder from a VAE and a flow checkpoint); "
        "vae-iou (a VAE checkpoint's occupancy IoU on --set FOLDER:KEY sets)",
    )
    train.add_argument("--config", help="experiment YAML/JSON (config/train_*)")
    train.add_argument("--vae", help="ship, vae-iou: the Structure-VAE checkpoint folder")
    train.add_argument("--flow", help="ship, flow-val: the flow checkpoint folder")
    train.add_argument(
        "--out", help="ship: the Stage A folder to write; vae-iou: the JSON report to write"
    )
    train.add_argument(
        "--set",
        action="append",
        default=[],
        dest="sets",
        metavar="FOLDER:KEY",
        help="vae-iou: an SDF set, e.g. datasets/grasp_test:hand_sdf (repeatable)",
    )
    train.add_argument("--views-per-shard", type=int, default=8,
                       help="reflow-pairs: views of each source shard given a pair")
    train.add_argument("--part", default="0/1", metavar="I/N",
                       help="reflow-pairs: only source shards numbered I mod N (N processes "
                       "share one pairs folder)")
    train.add_argument("--n", type=int, default=80, help="vae-iou: examples per set, spread evenly")
    train.add_argument(
        "--inference", help="ship: inference defaults (config/stage_a_inference.yaml); "
        "reflow-pairs: the teacher's sampler (its `sampler:` section)"
    )
    train.add_argument(
        "--version", help="ship: the model's version, MAJOR.MINOR.PATCH (CHANGELOG.md)"
    )
    train.add_argument(
        "--guidance-decoder", help="ship: a distilled guidance decoder (physgen train distill)"
    )
    train.add_argument("overrides", nargs="*", help="dotted overrides, e.g. optim.lr=3e-4")
    train.set_defaults(func=_cmd_train)
