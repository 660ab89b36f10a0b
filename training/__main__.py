"""``python -m mobman.training``: the same as ``mobman-train``."""

from mobman.training.cli import main

raise SystemExit(main(prog="python -m mobman.training"))
