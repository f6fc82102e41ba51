"""The ``physgen`` command line (``main``: the console script ``physgen = physgen_ros.cli:main``;
``python -m physgen_ros.cli``). The commands are grouped in the submodules.

Imports everything, lazily, inside each command; nothing imports it.
"""

from physgen_ros.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
