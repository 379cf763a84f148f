"""``python -m speedmpc.mpc.cli``: the ``speedmpc`` command line."""

import sys

from speedmpc.mpc.cli import main

sys.exit(main())
