"""``python -m mobman.eval``: the ``mobman-eval`` command line."""

import sys

from mobman.eval.cli import console_main

sys.exit(console_main())
