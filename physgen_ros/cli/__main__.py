"""``python -m physgen_ros.cli``: the ``physgen`` command line."""

import sys

from physgen_ros.cli.main import main

sys.exit(main())
