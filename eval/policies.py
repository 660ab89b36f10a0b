"""Which policies the harness can score, and how each is built inside a worker.

A :class:`PolicySpec` is a picklable recipe: worker processes rebuild the
policy from it next to their own env.  Three kinds:

* ``"controller"``: ``mobman.controllers.make(name, env, **params)`` for the
  names in :data:`CONTROLLER_NAMES`;
* ``"sb3"``: a saved Stable-Baselines3 run directory, loaded by
  ``mobman.training.runs.load_policy(run_dir, env_id, **params)``
  (``params={"sample_actions": True}`` scores actions drawn from the
  policy's distribution, seeded per episode, instead of its mode);
* ``"factory"``: ``"package.module:function"``, called as
  ``function(env, **params)`` (for policies outside the package).

Every policy follows SB3's ``predict(observation, state, episode_start,
deterministic)`` contract; one with a ``describe(state)`` method also reports
its mode per step, the others count as policies without modes.
"""

from __future__ import annotations

import importlib
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: Controller names accepted by ``--policy``.
CONTROLLER_NAMES = ("hybrid", "hybrid-paper", "pinv", "dls", "wln")

KINDS = ("controller", "sb3", "factory")


class PolicyError(ValueError):
    """A policy that cannot be built (unknown name, missing model, wrong env)."""


@dataclass(frozen=True)
class PolicySpec:
    """A recipe for one policy.

    Attributes
    ----------
    label:
        Name in results, tables and plots (unique within a run).
    kind:
        ``"controller"``, ``"sb3"`` or ``"factory"``.
    source:
        Controller name, run directory or ``"module:function"``.
    params:
        Keyword arguments of the constructor (JSON data).
    """

    label: str
    kind: str
    source: str
    params: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"policy kind must be one of {KINDS}, got {self.kind!r}")
        if not self.label or not isinstance(self.label, str):
            raise ValueError(f"policy label must be a non-empty string, got {self.label!r}")
        object.__setattr__(self, "params", dict(self.params))

    def to_json(self) -> dict[str, Any]:
        return {"label": self.label, "kind": self.kind, "source": self.source, "params": dict(self.params)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> PolicySpec:
        return cls(str(data["label"]), str(data["kind"]), str(data["source"]), dict(data.get("params") or {}))

    @property
    def slug(self) -> str:
        """The label reduced to ``[A-Za-z0-9._-]`` for file names."""
        return re.sub(r"[^A-Za-z0-9._-]+", "_", self.label).strip("_") or "policy"


def parse_policy(text: str, label: str | None = None, sample_actions: bool = False) -> PolicySpec:
    """Turn a ``--policy`` value into a spec: a controller name or a saved SB3 run directory.

    With ``sample_actions`` (``--stochastic``), ``text`` must be a run
    directory; its label ends in ``:sampled``.

    Raises
    ------
    PolicyError
        If ``text`` is neither a controller name nor an existing directory,
        or is a controller name with ``sample_actions``.
    """
    if text in CONTROLLER_NAMES:
        if sample_actions:
            raise PolicyError(f"policy {text!r} is a deterministic controller; sampled actions need a saved run")
        return PolicySpec(label or text, "controller", text)
    path = Path(text).expanduser()
    if path.is_dir():
        if sample_actions:
            name = f"sb3:{path.resolve().name}:sampled"
            return PolicySpec(label or name, "sb3", str(path.resolve()), {"sample_actions": True})
        return PolicySpec(label or f"sb3:{path.resolve().name}", "sb3", str(path.resolve()))
    if path.exists():
        raise PolicyError(f"policy {text!r} is a file; a saved run is a directory (the --out of mobman-train)")
    if os.sep in text or text.startswith("."):
        raise PolicyError(f"policy {text!r}: no such run directory")
    names = ", ".join(CONTROLLER_NAMES)
    raise PolicyError(f"unknown policy {text!r}; expected one of {names} or a saved run directory")


def _controllers():
    try:
        return importlib.import_module("mobman.controllers")
    except ImportError as error:
        raise PolicyError(f"the controllers package cannot be imported ({error})") from None


def build_policy(spec: PolicySpec, env: Any) -> Any:
    """Build the policy of ``spec`` for ``env`` (a ``gym.make`` env).

    Raises
    ------
    PolicyError
        With a message naming the policy, when it cannot be built.
    """
    env_id = env.spec.id if env.spec is not None else None
    if spec.kind == "controller":
        controllers = _controllers()
        make = getattr(controllers, "make", None)
        if make is None:
            raise PolicyError(f"policy {spec.source!r}: mobman.controllers has no make() in this installation")
        try:
            return make(spec.source, env, **spec.params)
        except (ValueError, KeyError, TypeError) as error:
            raise PolicyError(f"policy {spec.source!r} cannot be built for {env_id}: {error}") from None
    if spec.kind == "sb3":
        try:
            runs = importlib.import_module("mobman.training.runs")
        except ImportError:
            raise PolicyError(
                f"policy {spec.source!r} is a saved run, but loading runs needs mobman.training.runs, "
                "which this installation does not provide"
            ) from None
        is_run_dir = getattr(runs, "is_run_dir", None)
        if is_run_dir is not None and not is_run_dir(spec.source):
            raise PolicyError(f"policy {spec.source!r}: the directory holds no saved model")
        try:
            return runs.load_policy(spec.source, env_id, **spec.params)
        except (ValueError, FileNotFoundError, TypeError) as error:
            raise PolicyError(f"policy {spec.source!r}: {error}") from None
    module_name, _, attribute = spec.source.partition(":")
    try:
        factory = getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError, ValueError):
        raise PolicyError(f"policy factory {spec.source!r} cannot be imported") from None
    return factory(env, **spec.params)


def describer(policy: Any):
    """``policy.describe`` if the policy reports modes, else ``None``."""
    describe = getattr(policy, "describe", None)
    return describe if callable(describe) else None
