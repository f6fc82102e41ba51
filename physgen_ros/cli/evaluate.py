"""``physgen eval`` (the paper's tables on a held-out grasp set) and ``physgen bench`` (one
JSON line per benchmark).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path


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
    if args.checkpoint:
        cfg = replace(cfg, checkpoint=args.checkpoint)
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
    if args.reuse:
        from physgen_ros.eval.records import reusable_records

        try:
            n = len(reusable_records(cfg, Path(args.reuse)))
        except (FileNotFoundError, ValueError) as exc:
            print(f"physgen eval: --reuse: {exc}", file=sys.stderr)
            return 2
        print(f"physgen eval: reusing {n} records of {args.reuse}", file=sys.stderr)
    result = run_eval(cfg, args.out, reconstructor=reconstructor, progress=True, shard=shard,
                      mesh_folder=args.mesh_folder, reuse=args.reuse)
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
        "stage-a": lambda a: benchmark.bench_stage_a(
            a.checkpoint, repeats=a.repeats, precision=a.precision, views=a.views
        ),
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


def add_eval(sub: argparse._SubParsersAction) -> None:
    """``physgen eval``."""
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
    ev.add_argument("--checkpoint", default=None,
                    help="a Stage A folder for the model methods (overrides the config's)")
    ev.add_argument("--reuse", default=None, metavar="RUN",
                    help="a finished eval folder of the same code: its records this config "
                    "would compute the same way (same views, scoring, checkpoint, variant "
                    "folders) are taken instead of recomputed")
    ev.set_defaults(func=_cmd_eval)


def _run_method(text: str) -> tuple[str, str]:
    run, sep, method = text.rpartition(":")
    return (run, method) if sep and run else (text, "ours")


def _cmd_compare(args: argparse.Namespace) -> int:
    from physgen_ros.eval.aggregate import jsonable
    from physgen_ros.eval.compare import load_records, paired, table

    (run_a, m_a), (run_b, m_b) = _run_method(args.a), _run_method(args.b)
    try:
        result = paired(load_records(run_a), m_a, load_records(run_b), m_b)
    except (FileNotFoundError, ValueError) as exc:
        print(f"physgen compare: {exc}", file=sys.stderr)
        return 2
    print(table(result, f"{run_a}:{m_a}", f"{run_b}:{m_b}"))
    if args.out:
        Path(args.out).write_text(json.dumps(jsonable(
            {"a": f"{run_a}:{m_a}", "b": f"{run_b}:{m_b}", "bins": result}), indent=1))
    return 0


def add_compare(sub: argparse._SubParsersAction) -> None:
    """``physgen compare``."""
    cmp = sub.add_parser("compare", help="two evaluation runs paired per view (B against A)")
    cmp.add_argument("a", help="RUN[:METHOD] (an eval --out folder; method default: ours)")
    cmp.add_argument("b", help="RUN[:METHOD], e.g. runs/eval_full:baseline")
    cmp.add_argument("--out", default=None, help="also write the figures as JSON here")
    cmp.set_defaults(func=_cmd_compare)


def add_bench(sub: argparse._SubParsersAction) -> None:
    """``physgen bench``."""
    bench = sub.add_parser("bench", help="run a benchmark; prints one JSON line")
    bench.add_argument("name", choices=BENCH_NAMES)
    bench.add_argument("--repeats", type=int, default=5, help="timed repetitions")
    bench.add_argument("--checkpoint", default=None, help="stage-a, node: Stage A folder")
    bench.add_argument("--steps", type=int, default=None, help="node: sampler steps")
    bench.add_argument("--views", type=int, default=1,
                       help="stage-a: also the fused reconstruction of this many views")
    bench.add_argument(
        "--precision",
        choices=("auto", "fp32", "bf16"),
        default=None,
        help="stage-a: instead of the checkpoint's (node: --param precision=fp32)",
    )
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
