"""``physgen data generate | show | to-bag``: datasets of the synthetic engine.
"""

from __future__ import annotations

import argparse
import json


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
        mesh_split=args.mesh_split,
        compact=args.compact,
    )
    print(json.dumps(generate(cfg, args.out, parse_shard(args.shard), args.workers)))
    return 0


def _cmd_data_show(args: argparse.Namespace) -> int:
    from physgen_ros.data.contact_sheet import save_contact_sheet

    print(save_contact_sheet(args.dir, args.out, args.count, args.seed))
    return 0


def _cmd_data_to_bag(args: argparse.Namespace) -> int:
    from physgen_ros.data.bags import BagConfig, views_to_bag
    from physgen_ros.data.catalog import rebuild_object
    from physgen_ros.data.grasp_views import GraspViews
    from physgen_ros.data.storage import ShardedDataset
    from physgen_ros.hand.description import HandDescription
    from physgen_ros.touch.sensor_file import load_sensor_file

    folder, _, index = args.sample.partition(":")
    ds = ShardedDataset(folder)
    first = int(index or 0)
    # the next views of the sample's grasp, then the sample: a moving viewpoint, the grasp
    # unchanged, and the last frame (what a Trigger at the end reconstructs) is the sample
    indices = [*GraspViews(ds).frames(first, args.views), first] if args.views > 1 else [first]
    views = [ds[i] for i in indices]
    meta = views[-1][1]
    desc = HandDescription.load(meta.get("hand", "icub_left_hand_mk3"))
    obj = rebuild_object(meta["object"], args.mesh_folder)
    frames = args.frames if args.frames is not None else (3 if args.views == 1 else args.views)
    out = views_to_bag(
        views,
        args.out,
        load_sensor_file(desc.sensors_path()),
        desc.root_link,
        BagConfig(frames=frames, rate_hz=args.rate),
        object_mesh=obj.mesh,
    )
    print(out)
    return 0


def add_data(sub: argparse._SubParsersAction) -> None:
    """``physgen data``."""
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
    gen.add_argument("--mesh-split", default="all", choices=("all", "train", "val"),
                     help="a mesh folder's files: all, the nine tenths for training, or the "
                     "held-out tenth (data.generate.mesh_split)")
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
    tobag = dsub.add_parser("to-bag", help="write a grasp sample (or several views of its "
                            "grasp) as an MCAP rosbag2")
    tobag.add_argument("sample", help="DIR[:INDEX] of a grasp dataset (index 0 by default)")
    tobag.add_argument("out", help="bag folder to create")
    tobag.add_argument("--views", type=int, default=1,
                       help="the next N - 1 views of the sample's grasp, then the sample, one "
                       "per frame in turn (a moving viewpoint; default 1: a static stream)")
    tobag.add_argument("--frames", type=int, default=None,
                       help="frames in the bag (default: 3 for one view, else N: the last "
                       "frame is the sample)")
    tobag.add_argument("--rate", type=float, default=10.0, help="frames per second")
    tobag.add_argument("--mesh-folder", default=None, help="the meshes' folder, if it moved")
    tobag.set_defaults(func=_cmd_data_to_bag)
