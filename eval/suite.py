"""Seeded suites of initial conditions, so every policy starts from exactly the same states.

A :class:`Suite` is a list of :class:`InitialCondition` (platform pose, ``q``,
set-point) for one env id.  :func:`generate_suite` draws them once: episode
``i`` resets the env with the seed ``SeedSequence(seed).spawn(...)[i]`` and
records ``base_pose``, ``q`` and ``goal`` from the ``info`` of ``reset``.
Child seeds do not depend on how many episodes are drawn, so a suite of 100
episodes is the first 100 of a suite of 1,000 with the same seed.

Replaying uses ``env.reset(seed=..., options={"base_pose", "q", "goal"})``,
which sets the state exactly on every backend.  The starting-state
distribution belongs to the env and its task, not to the physics, so suites
are drawn on the ``"kinematic"`` backend whatever backend the episodes then
run on: the same suite serves both backends, and results on both are paired.

Suites are stored as JSON (``suite.json`` beside the results) with a
fingerprint: the SHA-256 of the canonical JSON of env id, seed, the
env keyword arguments that shape the starts and the conditions.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mobman.eval.storage import read_json, write_json

#: Env keyword arguments that do not change the starting state (dropped from a suite's identity).
BACKEND_KWARGS = frozenset({"backend", "backend_options", "render_mode"})

SUITE_FORMAT = 1


def _floats(name: str, values: Sequence[float], size: int | None = None) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if size is not None and len(out) != size:
        raise ValueError(f"{name} must have {size} entries, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be finite, got {list(out)}")
    return out


@dataclass(frozen=True)
class InitialCondition:
    """One start: the reset seed, platform pose, joint vector and set-point.

    Attributes
    ----------
    index:
        Position in the suite (episode number).
    seed:
        Seed passed to ``env.reset`` (it also seeds the env's generator).
    base_pose:
        ``(x, y, theta)`` of the axle midpoint [m, m, rad].
    q:
        Joint vector, shape ``(n,)`` [rad or m].
    goal:
        Set-point ``p*`` [m].
    """

    index: int
    seed: int
    base_pose: tuple[float, float, float]
    q: tuple[float, ...]
    goal: tuple[float, float]

    def __post_init__(self) -> None:
        if int(self.index) < 0:
            raise ValueError(f"index must be >= 0, got {self.index!r}")
        object.__setattr__(self, "index", int(self.index))
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "base_pose", _floats("base_pose", self.base_pose, 3))
        object.__setattr__(self, "q", _floats("q", self.q))
        object.__setattr__(self, "goal", _floats("goal", self.goal, 2))

    def reset_options(self) -> dict[str, Any]:
        """The ``options`` of ``env.reset`` that reproduce this start exactly."""
        return {"base_pose": self.base_pose, "q": self.q, "goal": self.goal}

    def to_json(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "seed": self.seed,
            "base_pose": list(self.base_pose),
            "q": list(self.q),
            "goal": list(self.goal),
        }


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

    @property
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

    def same_source(self, other: Suite) -> bool:
        """Whether both suites were drawn by the same env id, seed and start-shaping kwargs."""
        return (self.env_id, self.seed, dict(self.env_kwargs)) == (other.env_id, other.seed, dict(other.env_kwargs))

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
        try:
            if data.get("format") != SUITE_FORMAT:
                raise ValueError(f"unknown suite format {data.get('format')!r}")
            suite = cls(
                env_id=str(data["env_id"]),
                seed=int(data["seed"]),
                env_kwargs=dict(data["env_kwargs"]),
                conditions=tuple(
                    InitialCondition(c["index"], c["seed"], c["base_pose"], c["q"], c["goal"])
                    for c in data["conditions"]
                ),
            )
        except (KeyError, TypeError) as error:
            raise ValueError(f"malformed suite data: {error!r}") from None
        stored = data.get("fingerprint")
        if stored is not None and stored != suite.fingerprint:
            raise ValueError(f"suite fingerprint {stored!r} does not match its contents ({suite.fingerprint!r})")
        return suite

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
        A registered env id.
    episodes:
        Number of conditions (>= 0).
    seed:
        Suite seed (>= 0).
    env_kwargs:
        Keyword arguments of ``gym.make``; backend choices are replaced by the
        kinematic backend (see the module docstring).
    """
    import gymnasium as gym

    import mobman.envs  # noqa: F401  (registers the ids)

    kwargs = suite_env_kwargs(env_kwargs)
    seeds = reset_seeds(seed, episodes)
    env = gym.make(env_id, **kwargs, backend="kinematic")
    try:
        conditions = []
        for index, reset_seed in enumerate(seeds):
            _, info = env.reset(seed=reset_seed)
            conditions.append(InitialCondition(index, reset_seed, info["base_pose"], info["q"], info["goal"]))
    finally:
        env.close()
    return Suite(env_id, int(seed), kwargs, tuple(conditions))
