"""``python -m mobman.eval``: the ``mobman-eval`` command line."""

import sys

from mobman.eval.cli import main

sys.exit(main())
