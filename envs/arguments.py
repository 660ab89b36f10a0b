"""Command-line argument types shared by every mobman program.

``mobman-train``, ``mobman-eval``, the benchmarks and the demos read their
numbers and ``key=value`` options through these functions, so that one
spelling means the same thing everywhere: ``--env-kwargs
terminate_on_violation=false`` reaches training and evaluation as the same
``False``.

Examples
--------
>>> parse_assignments(["backend=kinematic", "dt=5e-2", "goal_clearance=None", "n_steps=1e3"], "--env-kwargs")
{'backend': 'kinematic', 'dt': 0.05, 'goal_clearance': None, 'n_steps': 1000}
>>> positive_int("2e5")
200000
"""

from __future__ import annotations

import argparse
import ast
import math
import re
from collections.abc import Sequence
from typing import Any

#: ``1e5``, ``2E6``, ``-3e2``: integers written with an exponent (YAML 1.1 reads them as text).
_INTEGER_EXPONENT = re.compile(r"[+-]?\d+[eE]\+?\d+")


def parse_value(text: str) -> Any:
    """One option value: a Python literal, else a YAML scalar or list, else the text itself.

    Python literals come first (``None``, ``True``, ``(1.0, 2.0)``, ``'text'``),
    then YAML (``true``, ``null``, ``[0.2, 0.4]``), as rl-zoo3's YAML files
    spell them.  An integer written with an exponent (``1e5``) is an exact
    ``int``, also beyond the float range (``1e400``);
    anything else that parses as neither (``kinematic``, ``lin_3e-4``,
    ``dict(net_arch=[64])``) stays text.  The empty value is ``""``.
    """
    stripped = text.strip()
    if not stripped:
        return ""
    if _INTEGER_EXPONENT.fullmatch(stripped):
        return _exponent_integer(stripped)
    try:
        return ast.literal_eval(stripped)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        pass
    import yaml

    try:
        value = yaml.safe_load(stripped)
    except yaml.YAMLError:
        return stripped
    return value


#: Largest exponent read as an exact integer (``1e400`` is; Python prints no integer of more digits).
_MAX_INTEGER_EXPONENT = 4000


def _exponent_integer(text: str) -> int | str:
    """``"2e5"`` as the exact integer 200000, also beyond the float range (``"1e400"`` is ``10**400``).

    A number that large reaches the env or program it is meant for, whose
    check refuses it by name (``dt must be a finite number, got 1e+400``)
    instead of an ``OverflowError`` here.  Beyond :data:`_MAX_INTEGER_EXPONENT`
    the text stays text, refused the same way.
    """
    mantissa, _, exponent = text.lower().partition("e")
    if int(exponent) > _MAX_INTEGER_EXPONENT:
        return text
    return int(mantissa) * 10 ** int(exponent)


def parse_assignments(items: Sequence[str] | None, what: str) -> dict[str, Any]:
    """``["key=value", ...]`` to a dict, each value read by :func:`parse_value`.

    Parameters
    ----------
    items:
        The option's arguments; ``None`` or empty gives ``{}``.
    what:
        The option's name (``"--env-kwargs"``), used in error messages.

    Raises
    ------
    ValueError
        On an item without ``=`` or whose key is not a Python name.
    """
    result: dict[str, Any] = {}
    for item in items or ():
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise ValueError(f"{what}: expected key=value with a Python name as key, got {item!r}")
        result[key] = parse_value(text)
    return result


def _integer(text: str) -> int | None:
    stripped = text.strip().replace("_", "")
    try:
        return int(stripped)
    except ValueError:
        pass
    try:
        number = float(stripped)
    except ValueError:
        return None
    return int(number) if number.is_integer() else None


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (``200000``, ``200_000`` or ``2e5``)."""
    value = _integer(text)
    if value is None or value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    value = _integer(text)
    if value is None or value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return value


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value
