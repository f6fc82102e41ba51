"""The ``physgen`` command line: demo, bench (and, as they land, reconstruct, replay, data,
train, eval).

Each subcommand is a thin ``main``-style function over the library; the work lives in the
modules where tests reach it.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path


def _cmd_demo(args: argparse.Namespace) -> int:
    if args.data_engine:
        from physgen_ros.data.engine_demo import run_engine_demo

        summary = run_engine_demo(args.out)
    else:
        from physgen_ros.replay.demo import run_demo

        summary = run_demo(args.out, args.checkpoint, steps=args.steps)
    print(json.dumps(summary, indent=2))
    print(f"outputs written to {args.out}/")
    return 0


def _cmd_data_generate(args: argparse.Namespace) -> int:
    from physgen_ros.data.generate import GenerateConfig, generate, parse_shard

    cfg = GenerateConfig(
        kind=args.kind,
        objects=args.objects,
        views=args.views,
        seed=args.seed,
        grasps_per_object=args.grasps_per_object,
        split=args.split,
        mesh_folder=args.mesh_folder,
        compact=args.compact,
    )
    print(json.dumps(generate(cfg, args.out, parse_shard(args.shard), args.workers)))
    return 0


def _cmd_data_show(args: argparse.Namespace) -> int:
    from physgen_ros.data.contact_sheet import save_contact_sheet

    print(save_contact_sheet(args.dir, args.out, args.count, args.seed))
    return 0


def _cmd_data_to_bag(args: argparse.Namespace) -> int:
    from physgen_ros.data.bags import sample_to_bag
    from physgen_ros.data.catalog import rebuild_object
    from physgen_ros.data.storage import ShardedDataset
    from physgen_ros.hand.description import HandDescription
    from physgen_ros.touch.sensor_file import load_sensor_file

    folder, _, index = args.sample.partition(":")
    arrays, meta = ShardedDataset(folder)[int(index or 0)]
    desc = HandDescription.load(meta.get("hand", "icub_left_hand_mk3"))
    obj = rebuild_object(meta["object"], args.mesh_folder)
    out = sample_to_bag(
        arrays,
        meta,
        args.out,
        load_sensor_file(desc.sensors_path()),
        desc.root_link,
        object_mesh=obj.mesh,
    )
    print(out)
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    if args.what == "ship":
        from physgen_ros.train.config import read_config_file
        from physgen_ros.train.ship import assemble_stage_a

        if not (args.vae and args.flow and args.out):
            raise ValueError("physgen train ship needs --vae, --flow and --out")
        inference = read_config_file(args.inference) if args.inference else None
        result = assemble_stage_a(args.vae, args.flow, args.out, inference=inference)
        print(json.dumps({"out": args.out, "hand": result["hand"]}))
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
    else:
        from physgen_ros.train.flow import encode_main
        from physgen_ros.train.flow import main as train_flow
        from physgen_ros.train.flow_config import load_flow_config

        cfg = load_flow_config(args.config, args.overrides)
        result = encode_main(cfg) if args.what == "encode" else train_flow(cfg)
    print(json.dumps(result))
    return 0


def _cmd_reconstruct(args: argparse.Namespace) -> int:
    from dataclasses import replace

    import numpy as np

    from physgen_ros.data.catalog import rebuild_object
    from physgen_ros.data.samples import sample_observation
    from physgen_ros.data.storage import ShardedDataset
    from physgen_ros.inference.pipeline import Reconstructor
    from physgen_ros.replay.preview import write_outputs
    from physgen_ros.resources import default_checkpoint

    folder, _, index = args.sample.partition(":")
    arrays, meta = ShardedDataset(folder)[int(index or 0)]
    obs = sample_observation(arrays, meta)
    rec = Reconstructor.from_checkpoint(args.checkpoint or default_checkpoint())
    sampler = rec.cfg.sampler
    if args.steps is not None:
        sampler = replace(sampler, steps=args.steps)
    if args.no_guidance:
        sampler = replace(sampler, guidance=replace(sampler.guidance, enabled=False))
    gt_mesh = rebuild_object(meta["object"], args.mesh_folder).mesh.copy()  # fails first
    gt_mesh.apply_transform(np.asarray(meta["camera_T_object"]))
    result = rec.reconstruct(obs, seed=args.seed, k=args.k, sampler=sampler)
    hand = rec.hand.posed_mesh(obs.joint_positions, obs.camera_T_root)
    summary = write_outputs(obs, result, args.out, hand.vertices, gt_mesh)
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    topics = dict(r.split("=", 1) for r in args.remap)

    def log(line: str) -> None:  # one-line reports: a recovered bag, no frame
        print(f"physgen replay: {line}", file=sys.stderr)

    if args.live:
        from physgen_ros.replay.live import replay_live

        if args.loop and not args.restamp:
            raise ValueError("--loop needs --restamp (a node drops repeated, older stamps)")
        try:
            result = replay_live(
                args.bag,
                rate=args.rate,
                topics=topics,
                loop=args.loop,
                restamp=args.restamp,
                log=log,
            )
        except KeyboardInterrupt:
            return 0
        print(json.dumps(result, indent=2))
        return 0
    if not args.out:
        raise ValueError("physgen replay needs --out (or --live to republish over DDS)")
    from physgen_ros.inference.pipeline import Reconstructor
    from physgen_ros.replay.bag_replay import replay_bag
    from physgen_ros.resources import default_checkpoint

    rec = Reconstructor.from_checkpoint(args.checkpoint or default_checkpoint())
    summary = replay_bag(
        args.bag, rec, args.out, args.camera_T_root, topics, max_frames=args.max_frames, log=log
    )
    print(json.dumps({k: v for k, v in summary.items() if k != "frames"}, indent=2))
    if not summary["reconstructed"]:
        errors = [f["error"] for f in summary["frames"] if "error" in f]
        why = f"first error: {errors[0]}" if errors else "no synchronised group of its inputs"
        log(f"no frame could be reconstructed from {args.bag} ({' '.join(why.split())})")
    return 0 if summary["reconstructed"] else 1


def _cmd_eval(args: argparse.Namespace) -> int:
    from dataclasses import replace

    import yaml

    from physgen_ros.eval.config import EvalConfig
    from physgen_ros.eval.protocol import run_eval
    from physgen_ros.resources import default_checkpoint

    data = yaml.safe_load(Path(args.config).read_text()) or {}
    for key in ("seeds", "methods"):
        if key in data:
            data[key] = tuple(data[key])
    cfg = EvalConfig.from_dict(data)
    if args.quick:
        cfg = replace(cfg, max_samples=min(cfg.max_samples or 6, 6), seeds=cfg.seeds[:1])
    if args.no_noise:
        cfg = replace(cfg, noise=())
    reconstructor = None
    if any(m.startswith("ours") for m in cfg.methods):
        from physgen_ros.inference.pipeline import Reconstructor

        try:
            reconstructor = Reconstructor.from_checkpoint(cfg.checkpoint or default_checkpoint())
        except FileNotFoundError as exc:
            print(f"physgen eval: model methods skipped: {exc}", file=sys.stderr)
    shard = None
    if args.shard:
        try:
            i, n = (int(x) for x in args.shard.split("/"))
        except ValueError:
            print(f"physgen eval: --shard wants I/N, got {args.shard!r}", file=sys.stderr)
            return 2
        shard = (i, n)
    result = run_eval(cfg, args.out, reconstructor=reconstructor, progress=True, shard=shard,
                      mesh_folder=args.mesh_folder)
    if shard is not None:
        print(json.dumps({"shard": args.shard, "records": len(result["records"])}))
        return 0
    print(json.dumps({"files": result["files"], "skipped": result["skipped"]}, indent=2))
    return 0


def _bench_registry() -> dict[str, Callable[[argparse.Namespace], dict]]:
    from physgen_ros.bench import benchmark
    from physgen_ros.bench import hand_sdf as bench_hand

    return {
        "sdf": lambda a: benchmark.bench_sdf(repeats=a.repeats),
        "hand-sdf": lambda a: bench_hand.bench_hand_sdf(repeats=max(a.repeats, 1)),
        "data": lambda a: benchmark.bench_data(),
        "stage-a": lambda a: benchmark.bench_stage_a(a.checkpoint, repeats=a.repeats),
        "node": _bench_node,
    }


def _bench_node(args: argparse.Namespace) -> dict:
    import yaml

    from physgen_ros.bench.node import bench_node

    params = {}
    for item in args.param:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"physgen bench node: --param wants NAME=VALUE, got {item!r}")
        params[key] = yaml.safe_load(value)  # 20 → int, 20.0 → float, true → bool
    return bench_node(
        args.checkpoint,
        repeats=args.repeats,
        steps=args.steps,
        idle_s=args.idle_s,
        node_params=params,
    )


def _cmd_bench(args: argparse.Namespace) -> int:
    result = _bench_registry()[args.name](args)
    print(json.dumps(result))
    return 0


BENCH_NAMES = ("sdf", "hand-sdf", "data", "stage-a", "node")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for tests and docs)."""
    parser = argparse.ArgumentParser(
        prog="physgen",
        description="Physically grounded reconstruction of hand-held objects.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser(
        "demo", help="the shipped model on the bundled sample bags (node path); writes outputs"
    )
    demo.add_argument("--out", default="physgen_out", help="output folder (default: %(default)s)")
    demo.add_argument("--checkpoint", default=None, help="Stage A folder (default: shipped)")
    demo.add_argument("--steps", type=int, default=None, help="sampler steps (default: model's)")
    demo.add_argument(
        "--data-engine", action="store_true", help="instead: the data engine's sample + bag demo"
    )
    demo.set_defaults(func=_cmd_demo)

    data = sub.add_parser("data", help="generate, inspect and export datasets")
    dsub = data.add_subparsers(dest="data_command", required=True)
    gen = dsub.add_parser("generate", help="generate (or resume) a dataset folder")
    gen.add_argument("--kind", choices=("pretrain", "grasp"), required=True)
    gen.add_argument("--out", required=True, help="dataset folder")
    gen.add_argument("--objects", type=int, required=True, help="number of objects (shards)")
    gen.add_argument("--grasps-per-object", type=int, default=10)
    gen.add_argument("--views", type=int, default=24, help="camera views per grasp / object")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument(
        "--split",
        default="train",
        choices=("train", "test", "test_unseen_families", "test_unseen_instances"),
    )
    gen.add_argument("--mesh-folder", default=None, help="use these meshes (metres) instead")
    gen.add_argument("--shard", default="0/1", help="i/N: this machine's share of the shards")
    gen.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    gen.add_argument("--compact", action="store_true",
                     help="store SDFs with the compact codec (~3x smaller; storage.encode_sdf)")
    gen.set_defaults(func=_cmd_data_generate)
    show = dsub.add_parser("show", help="contact sheet PNG of random samples")
    show.add_argument("dir")
    show.add_argument("--out", required=True)
    show.add_argument("--count", type=int, default=8)
    show.add_argument("--seed", type=int, default=0)
    show.set_defaults(func=_cmd_data_show)
    tobag = dsub.add_parser("to-bag", help="write one grasp sample as an MCAP rosbag2")
    tobag.add_argument("sample", help="DIR[:INDEX] of a grasp dataset (index 0 by default)")
    tobag.add_argument("out", help="bag folder to create")
    tobag.add_argument("--mesh-folder", default=None, help="the meshes' folder, if it moved")
    tobag.set_defaults(func=_cmd_data_to_bag)

    rec = sub.add_parser(
        "reconstruct",
        help="reconstruct one grasp sample; writes mesh, pose, "
        "preview and metrics against ground truth",
    )
    rec.add_argument("sample", help="DIR[:INDEX] of a grasp dataset")
    rec.add_argument("--out", required=True)
    rec.add_argument("--checkpoint", default=None, help="Stage A folder (default: shipped)")
    rec.add_argument("--steps", type=int, default=None, help="Euler steps (default 25)")
    rec.add_argument("--k", type=int, default=None, help="best of K seeds (default 1)")
    rec.add_argument("--seed", type=int, default=None, help="first seed (default 42)")
    rec.add_argument("--no-guidance", action="store_true", help="plain CFG sampling")
    rec.add_argument("--mesh-folder", default=None, help="the meshes' folder, if it moved")
    rec.set_defaults(func=_cmd_reconstruct)

    rep = sub.add_parser(
        "replay", help="reconstruct a rosbag2 through the node's path, or republish it (--live)"
    )
    rep.add_argument("bag", help="rosbag2 folder (MCAP or sqlite3)")
    rep.add_argument("--out", help="output folder (offline replay)")
    rep.add_argument(
        "--live", action="store_true", help="republish over DDS at the recorded rate for a node"
    )
    rep.add_argument("--rate", type=float, default=1.0, help="--live: speed factor")
    rep.add_argument("--loop", action="store_true", help="--live: repeat (needs --restamp)")
    rep.add_argument(
        "--restamp", action="store_true", help="--live: shift stamps to now (keeps their gaps)"
    )
    rep.add_argument("--checkpoint", default=None, help="Stage A folder (default: shipped)")
    rep.add_argument(
        "--camera-T-root",
        dest="camera_T_root",
        default="ground-truth",
        help="ground-truth | description | x,y,z,r,p,y (default: %(default)s)",
    )
    rep.add_argument(
        "--remap",
        action="append",
        default=[],
        metavar="KEY=TOPIC",
        help="e.g. image=/head/color/image_rect; keys: "
        + ", ".join(
            ("image", "camera_info", "object_mask", "hand_mask", "joint_states", "tactile")
        ),
    )
    rep.add_argument("--max-frames", type=int, default=None)
    rep.set_defaults(func=_cmd_replay)

    ev = sub.add_parser("eval", help="the paper's tables on a held-out grasp dataset")
    ev.add_argument("--config", required=True, help="config/eval_full.yaml or eval_quick.yaml")
    ev.add_argument("--out", required=True)
    ev.add_argument("--quick", action="store_true", help="≤ 6 samples, one seed")
    ev.add_argument(
        "--shard",
        help="I/N: compute every N-th sample from the I-th into --out and stop; run N of "
        "these in parallel, then once without --shard to write the outputs",
    )
    ev.add_argument(
        "--no-noise", action="store_true", help="clean inputs only (skip the config's noise runs)"
    )
    ev.add_argument("--mesh-folder", default=None,
                    help="where a mesh-folder test set's meshes are now, if they moved")
    ev.set_defaults(func=_cmd_eval)

    train = sub.add_parser("train", help="train a model (resumes from its out folder)")
    train.add_argument(
        "what",
        choices=("vae", "encode", "flow", "ship", "vae-iou"),
        help="vae; encode (pre-encode a flow config's datasets to latents); flow; ship "
        "(assemble a Stage A folder from a VAE and a flow checkpoint); vae-iou (a VAE "
        "checkpoint's occupancy IoU on --set FOLDER:KEY sets)",
    )
    train.add_argument("--config", help="experiment YAML/JSON (config/train_*)")
    train.add_argument("--vae", help="ship, vae-iou: the Structure-VAE checkpoint folder")
    train.add_argument("--flow", help="ship: the flow checkpoint folder")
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
    train.add_argument("--n", type=int, default=80, help="vae-iou: examples per set, spread evenly")
    train.add_argument(
        "--inference", help="ship: inference defaults (config/stage_a_inference.yaml)"
    )
    train.add_argument("overrides", nargs="*", help="dotted overrides, e.g. optim.lr=3e-4")
    train.set_defaults(func=_cmd_train)

    bench = sub.add_parser("bench", help="run a benchmark; prints one JSON line")
    bench.add_argument("name", choices=BENCH_NAMES)
    bench.add_argument("--repeats", type=int, default=5, help="timed repetitions")
    bench.add_argument("--checkpoint", default=None, help="stage-a, node: Stage A folder")
    bench.add_argument("--steps", type=int, default=None, help="node: sampler steps")
    bench.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="node: a reconstruction_node parameter, e.g. input_poll_rate=20.0 (repeatable)",
    )
    bench.add_argument(
        "--idle-s", type=float, default=5.0, help="node: idle window for idle_cpu_percent [s]"
    )
    bench.set_defaults(func=_cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``physgen`` console script."""
    parser = build_parser()
    # Overrides may follow --config (``train vae --config F optim.lr=3e-4``), where argparse
    # no longer matches positionals: collect the leftovers for train, reject them elsewhere.
    args, extra = parser.parse_known_args(argv)
    if extra:
        if args.command != "train" or any(e.startswith("-") for e in extra):
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        args.overrides = [*args.overrides, *extra]
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"physgen {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
