"""``physgen demo``, ``physgen reconstruct``, ``physgen replay``: the commands that run the
Reconstructor (the live node's path) and write its outputs.
"""

from __future__ import annotations

import argparse
import json
import sys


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
        args.bag, rec, args.out, args.camera_T_root, topics, max_frames=args.max_frames, log=log,
        last_only=args.last,
    )
    print(json.dumps({k: v for k, v in summary.items() if k != "frames"}, indent=2))
    if not summary["reconstructed"]:
        errors = [f["error"] for f in summary["frames"] if "error" in f]
        why = f"first error: {errors[0]}" if errors else "no synchronised group of its inputs"
        log(f"no frame could be reconstructed from {args.bag} ({' '.join(why.split())})")
    return 0 if summary["reconstructed"] else 1


def add_demo(sub: argparse._SubParsersAction) -> None:
    """``physgen demo``."""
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


def add_reconstruct(sub: argparse._SubParsersAction) -> None:
    """``physgen reconstruct``."""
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


def add_replay(sub: argparse._SubParsersAction) -> None:
    """``physgen replay``."""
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
    rep.add_argument("--last", action="store_true",
                     help="reconstruct only the last frame (fusing the earlier ones of its grasp)")
    rep.add_argument(
        "--camera-T-root",
        dest="camera_T_root",
        default="auto",
        help="auto (the bag's camera_T_root stream where it has one, else ground-truth) | "
        "topic | ground-truth | description | x,y,z,r,p,y (default: %(default)s)",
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
