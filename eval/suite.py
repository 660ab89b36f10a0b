"""Seeded suites of initial conditions, so every policy starts from exactly the same states.

A :class:`Suite` is a list of :class:`InitialCondition` for one env id.
:func:`generate_suite` draws them once: episode ``i`` resets the env with the
seed ``SeedSequence(seed).spawn(...)[i]`` and records the env's own
``info["initial_condition"]`` of that reset -- the reset options that
reproduce the episode exactly (``base_pose``, ``q`` and ``goal`` for the
reach ids; ``base_pose``, ``q``, ``path_origin`` and ``path_angle`` for the
path-following ids).  The harness stores and replays that dict as it is, so a
task that adds options needs no change here.  Child seeds do not depend on how
many episodes are drawn, so a suite of 100 episodes is the first 100 of a
suite of 1,000 with the same seed.

Replaying uses ``env.reset(seed=..., options=condition.reset_options())``,
which sets the state exactly on every backend.  The starting-state
distribution belongs to the env and its task, not to the physics, so suites
are drawn on the ``"kinematic"`` backend whatever backend the episodes then
run on: the same suite serves both backends, and results on both are paired.

Suites are stored as JSON (``suite.json`` beside the results) with a
fingerprint: the SHA-256 of the canonical JSON of env id, seed, the
env keyword arguments that shape the starts and the conditions.  Format 2
stores each condition as ``{"index", "seed", "options": {...}}``; format 1
(reach ids only, ``base_pose``, ``q`` and ``goal`` as fields of the
condition) is still read, its fingerprint checked as it was written, and is
rewritten as format 2 when the suite is saved again.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from mobman.eval.storage import read_json, write_json

#: Env keyword arguments that do not change the starting state (dropped from a suite's identity).
BACKEND_KWARGS = frozenset({"backend", "backend_options", "render_mode"})

SUITE_FORMAT = 2
#: Suite formats :meth:`Suite.from_json` reads (1: reach starts with ``base_pose``, ``q``, ``goal`` fields).
READABLE_FORMATS = (1, 2)
#: The fields of a format-1 condition, which are its reset options.
_FORMAT_1_OPTIONS = ("base_pose", "q", "goal")

#: A frozen reset-option value: a float, a string, a bool, ``None`` or a tuple of those.
OptionValue = Any


def _freeze(name: str, value: Any) -> OptionValue:
    """JSON-like reset-option value to an immutable one (finite floats, nested tuples)."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, float, np.integer, np.floating)):
        number = float(value)
        if not math.isfinite(number):
            raise ValueError(f"reset option {name!r} must be finite, got {value!r}")
        return number
    if isinstance(value, (list, tuple, np.ndarray)):
        return tuple(_freeze(name, item) for item in (value.tolist() if isinstance(value, np.ndarray) else value))
    raise ValueError(f"reset option {name!r} must be numbers, strings, booleans or lists of them, got {value!r}")


def _thaw(value: OptionValue) -> Any:
    """Inverse of :func:`_freeze`: tuples back to lists (JSON data, and what ``reset`` accepts)."""
    return [_thaw(item) for item in value] if isinstance(value, tuple) else value


@dataclass(frozen=True)
class InitialCondition:
    """One start: the reset seed and the reset options that reproduce it exactly.

    Attributes
    ----------
    index:
        Position in the suite (episode number).
    seed:
        Seed passed to ``env.reset`` (it also seeds the env's generator).
    options:
        ``info["initial_condition"]`` of the reset that drew this start, as
        sorted ``(name, value)`` pairs with lists frozen to tuples; e.g.
        ``base_pose`` ``(x, y, theta)`` [m, m, rad], ``q`` ``(n,)`` [rad or m],
        ``goal`` [m] or ``path_origin`` [m] and ``path_angle`` [rad].  A
        mapping is accepted and converted.
    """

    index: int
    seed: int
    options: tuple[tuple[str, OptionValue], ...]

    def __post_init__(self) -> None:
        if int(self.index) < 0:
            raise ValueError(f"index must be >= 0, got {self.index!r}")
        object.__setattr__(self, "index", int(self.index))
        object.__setattr__(self, "seed", int(self.seed))
        pairs = self.options.items() if isinstance(self.options, Mapping) else self.options
        options = {}
        for name, value in pairs:
            if not isinstance(name, str):
                raise ValueError(f"reset option names must be strings, got {name!r}")
            options[name] = _freeze(name, value)
        if not options:
            raise ValueError(f"initial condition {self.index} holds no reset options")
        object.__setattr__(self, "options", tuple(sorted(options.items())))

    def get(self, name: str, default: Any = None) -> Any:
        """The reset option ``name`` (lists as tuples), or ``default`` if this start has none."""
        for key, value in self.options:
            if key == name:
                return value
        return default

    @property
    def base_pose(self) -> tuple[float, float, float] | None:
        """``(x, y, theta)`` of the platform [m, m, rad], if recorded."""
        return self.get("base_pose")

    @property
    def q(self) -> tuple[float, ...] | None:
        """Joint vector [rad or m], if recorded."""
        return self.get("q")

    @property
    def goal(self) -> tuple[float, float] | None:
        """Set-point ``p*`` [m] of a reach start; ``None`` for a path-following start."""
        return self.get("goal")

    def reset_options(self) -> dict[str, Any]:
        """The ``options`` of ``env.reset`` that reproduce this start exactly (a fresh dict)."""
        return {name: _thaw(value) for name, value in self.options}

    def to_json(self) -> dict[str, Any]:
        return {"index": self.index, "seed": self.seed, "options": self.reset_options()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> InitialCondition:
        """Rebuild a condition of format 2 (``options``) or format 1 (``base_pose``, ``q``, ``goal`` fields)."""
        if "options" in data:
            return cls(data["index"], data["seed"], data["options"])
        return cls(data["index"], data["seed"], tuple((name, data[name]) for name in _FORMAT_1_OPTIONS))

    def _format_1_json(self) -> dict[str, Any]:
        # the layout format-1 fingerprints were computed from
        return {"index": self.index, "seed": self.seed, **{name: _thaw(self.get(name)) for name in _FORMAT_1_OPTIONS}}


def canonical_env_kwargs(env_kwargs: Mapping[str, Any] | None) -> dict[str, Any]:
    """Sorted, JSON-checked copy of env keyword arguments; ``ValueError`` if one is not JSON data."""
    kwargs = dict(env_kwargs or {})
    for key, value in kwargs.items():
        if not isinstance(key, str):
            raise ValueError(f"env keyword names must be strings, got {key!r}")
        try:
            json.dumps(value, allow_nan=False)
        except (TypeError, ValueError):
            raise ValueError(
                f"env keyword {key}={value!r} cannot be stored with the results; use numbers, strings, "
                "booleans, None, lists or dicts"
            ) from None
    return {key: kwargs[key] for key in sorted(kwargs)}


def suite_env_kwargs(env_kwargs: Mapping[str, Any] | None) -> dict[str, Any]:
    """The part of ``env_kwargs`` that shapes starting states (backend choices dropped)."""
    return {k: v for k, v in canonical_env_kwargs(env_kwargs).items() if k not in BACKEND_KWARGS}


@dataclass(frozen=True)
class Suite:
    """A seeded list of initial conditions for one env id.

    Attributes
    ----------
    env_id:
        Registered env id.
    seed:
        The suite seed that derived every reset seed.
    env_kwargs:
        Env keyword arguments that shape the starts (backend choices excluded).
    conditions:
        The starts, ``conditions[i].index == i``.
    """

    env_id: str
    seed: int
    env_kwargs: Mapping[str, Any]
    conditions: tuple[InitialCondition, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "env_kwargs", suite_env_kwargs(self.env_kwargs))
        object.__setattr__(self, "conditions", tuple(self.conditions))
        for i, condition in enumerate(self.conditions):
            if condition.index != i:
                raise ValueError(f"conditions[{i}] has index {condition.index}; indices must be 0, 1, 2, ...")

    def __len__(self) -> int:
        return len(self.conditions)

    @functools.cached_property
    def fingerprint(self) -> str:
        """SHA-256 (hex, 16 characters) of env id, seed, env kwargs and conditions."""
        text = json.dumps(self._identity(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]

    def _identity(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "seed": self.seed,
            "env_kwargs": dict(self.env_kwargs),
            "conditions": [c.to_json() for c in self.conditions],
        }

    def head(self, episodes: int) -> Suite:
        """The first ``episodes`` conditions."""
        if not 0 <= episodes <= len(self):
            raise ValueError(f"episodes must lie in 0..{len(self)}, got {episodes!r}")
        return Suite(self.env_id, self.seed, self.env_kwargs, self.conditions[:episodes])

    def to_json(self) -> dict[str, Any]:
        return {"format": SUITE_FORMAT, "fingerprint": self.fingerprint, **self._identity()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Suite:
        """Rebuild a suite; ``ValueError`` if the data is malformed or its fingerprint does not match."""
        version = data.get("format") if isinstance(data, Mapping) else None
        if version not in READABLE_FORMATS:
            raise ValueError(
                f"unknown suite format {version!r}; this version of mobman reads formats {list(READABLE_FORMATS)}"
            )
        try:
            suite = cls(
                env_id=str(data["env_id"]),
                seed=int(data["seed"]),
                env_kwargs=dict(data["env_kwargs"]),
                conditions=tuple(InitialCondition.from_json(c) for c in data["conditions"]),
            )
        except (KeyError, TypeError, AttributeError) as error:
            raise ValueError(f"malformed suite data: {error!r}") from None
        stored = data.get("fingerprint")
        expected = suite.fingerprint if version == SUITE_FORMAT else suite._format_1_fingerprint()
        if stored is not None and stored != expected:
            raise ValueError(f"suite fingerprint {stored!r} does not match its contents ({expected!r})")
        return suite

    def _format_1_fingerprint(self) -> str:
        identity = {**self._identity(), "conditions": [c._format_1_json() for c in self.conditions]}
        text = json.dumps(identity, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]

    def save(self, path: str | os.PathLike) -> None:
        """Write the suite as JSON, atomically."""
        write_json(path, self.to_json())

    @classmethod
    def load(cls, path: str | os.PathLike) -> Suite:
        """Read a suite written by :meth:`save`."""
        try:
            data = read_json(path)
        except json.JSONDecodeError as error:
            raise ValueError(f"{path} is not valid JSON ({error.msg})") from None
        return cls.from_json(data)


def reset_seeds(seed: int, episodes: int) -> list[int]:
    """Reset seed of each episode, derived from the suite seed (independent of ``episodes``)."""
    if int(episodes) < 0:
        raise ValueError(f"episodes must be >= 0, got {episodes!r}")
    if int(seed) < 0:
        raise ValueError(f"seed must be >= 0, got {seed!r}")
    children = np.random.SeedSequence(int(seed)).spawn(int(episodes))
    return [int(child.generate_state(1, np.uint32)[0]) for child in children]


def generate_suite(env_id: str, episodes: int, seed: int, env_kwargs: Mapping[str, Any] | None = None) -> Suite:
    """Draw ``episodes`` initial conditions of ``env_id`` from ``seed``.

    Parameters
    ----------
    env_id:
        A registered env id or a ``module:id`` (stored as given).
    episodes:
        Number of conditions (>= 0).
    seed:
        Suite seed (>= 0).
    env_kwargs:
        Keyword arguments of ``gym.make``; backend choices are replaced by the
        kinematic backend (see the module docstring).
    """
    from mobman.envs.ids import make_env

    kwargs = suite_env_kwargs(env_kwargs)
    seeds = reset_seeds(seed, episodes)
    env = make_env(env_id, kwargs, backend="kinematic")
    try:
        conditions = []
        for index, reset_seed in enumerate(seeds):
            _, info = env.reset(seed=reset_seed)
            if "initial_condition" not in info:
                raise ValueError(f"env {env_id} reports no info['initial_condition'] at reset; it cannot be replayed")
            conditions.append(InitialCondition(index, reset_seed, info["initial_condition"]))
    finally:
        env.close()
    return Suite(env_id, int(seed), kwargs, tuple(conditions))
