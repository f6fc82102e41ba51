"""The ``physgen`` command line: the parser and ``main`` (the ``physgen`` console script).

The commands live by group beside this module: ``reconstruct`` (demo, reconstruct, replay),
``data``, ``train``, ``evaluate`` (eval, compare, bench). Each is a thin ``main``-style
function over the library; the work lives in the modules where tests reach it, and each
imports what it needs when it runs, so ``physgen --help`` stays quick.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from physgen_ros.cli import data, evaluate, reconstruct, train


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for tests and docs)."""
    parser = argparse.ArgumentParser(
        prog="physgen",
        description="Physically grounded reconstruction of hand-held objects.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (
        reconstruct.add_demo,
        data.add_data,
        reconstruct.add_reconstruct,
        reconstruct.add_replay,
        evaluate.add_eval,
        evaluate.add_compare,
        train.add_train,
        evaluate.add_bench,
    ):
        add(sub)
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
