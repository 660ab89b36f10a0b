"""What a figure was measured with: the platform, the package versions and the cores this process may use.

Every stored result (an evaluation's ``run.json``, a training run's
``versions.yml``, a docs study's provenance, a benchmark's JSON) records
these through the two functions here.
"""

from __future__ import annotations

import os
import platform
from collections.abc import Sequence
from importlib import metadata

#: Packages whose versions an evaluation stores with every command.
EVALUATION_PACKAGES = (
    "mobman",
    "gymnasium",
    "numpy",
    "pymunk",
    "stable-baselines3",
    "sb3-contrib",
    "torch",
    "matplotlib",
)


def available_cores() -> int:
    """CPU cores this process may run on (its affinity where the platform has one), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # no affinity (macOS, Windows)
        return max(1, os.cpu_count() or 1)


def package_versions(packages: Sequence[str] = EVALUATION_PACKAGES) -> dict[str, str | None]:
    """``{"python": .., "platform": .., package: version}`` for each of ``packages`` (``None``: not installed)."""
    versions: dict[str, str | None] = {"python": platform.python_version(), "platform": platform.platform()}
    for name in packages:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions
