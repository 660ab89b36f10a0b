"""Which policies the harness can score, and how each is built inside a worker.

A :class:`PolicySpec` is a picklable recipe: worker processes rebuild the
policy from it next to their own env.  Five kinds:

* ``"controller"``: ``mobman.controllers.make(name, env, **params)`` for the
  names in :data:`CONTROLLER_NAMES`;
* ``"sb3"``: a ``mobman-train`` run directory, loaded by
  ``mobman.training.runs.load_policy(run_dir, env_id, **params)``
  (``params={"sample_actions": True}`` scores actions drawn from the
  policy's distribution, seeded per episode, instead of its mode;
  ``params={"batched": True}`` steps it as a batch, see
  :func:`predicts_batches`);
* ``"sb3-zip"``: a bare SB3 model file (``model.save("agent")`` ->
  ``agent.zip``), loaded by ``mobman.training.runs.load_zip_policy``;
* ``"rl-zoo3"``: an rl-zoo3 run directory (``logs/<algo>/<env name>_<n>``),
  loaded by ``mobman.training.runs.load_zoo_policy`` with its VecNormalize
  statistics where it has them;
* ``"factory"``: ``"package.module:function"``, called as
  ``function(env, **params)`` (for policies outside the package).

The saved kinds are checked against the env (env id where the source records
it, observation and action spaces) and refused with both named when they
differ.

.. warning:: A saved policy is code: SB3 zips, ``vecnormalize.pkl`` and the
   other pickles run what they contain when loaded.  Only score policies you trust.

Every policy follows SB3's ``predict(observation, state, episode_start,
deterministic)`` contract; one with a ``describe(state)`` method also reports
its mode per step, the others count as policies without modes.

:func:`predicts_batches` says which policies the harness steps as a batch
(:mod:`mobman.eval.batched`): the scripted controllers, and any other policy
that sets the attribute ``predicts_batches = True`` (its ``predict`` then
takes a batch of observations with one row of ``state`` per env and gives
each row exactly what it gives that row alone).  Saved SB3 models run one
episode at a time unless their spec asks for batches (``mobman-eval
--batch-models``): see :func:`predicts_batches`.
"""

from __future__ import annotations

import importlib
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

#: Controller names accepted by ``--policy``.
CONTROLLER_NAMES = ("hybrid", "hybrid-paper", "pinv", "dls", "wln")

KINDS = ("controller", "sb3", "sb3-zip", "rl-zoo3", "factory")

#: The kinds that load a saved SB3 model (they accept ``params={"sample_actions": True}``).
SAVED_KINDS = ("sb3", "sb3-zip", "rl-zoo3")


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
        One of :data:`KINDS`.
    source:
        Controller name, run directory, model file or ``"module:function"``
        (saved policies: the resolved path).
    params:
        Keyword arguments of the constructor (JSON data).
    """

    label: str
    kind: str
    source: str
    params: Mapping[str, Any] = field(default_factory=dict)
    #: Saved kinds: a digest of the model files (:func:`saved_fingerprint`) when the spec was made; ``None`` if
    #: unknown (a results folder written before specs carried it, or a model that could not be read).
    fingerprint: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"policy kind must be one of {KINDS}, got {self.kind!r}")
        if not self.label or not isinstance(self.label, str):
            raise ValueError(f"policy label must be a non-empty string, got {self.label!r}")
        object.__setattr__(self, "params", dict(self.params))

    def to_json(self) -> dict[str, Any]:
        data = {"label": self.label, "kind": self.kind, "source": self.source, "params": dict(self.params)}
        return data if self.fingerprint is None else {**data, "fingerprint": self.fingerprint}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> PolicySpec:
        fingerprint = data.get("fingerprint")
        return cls(
            str(data["label"]),
            str(data["kind"]),
            str(data["source"]),
            dict(data.get("params") or {}),
            None if fingerprint is None else str(fingerprint),
        )

    @property
    def slug(self) -> str:
        """The label reduced to ``[A-Za-z0-9._-]`` for file names."""
        return re.sub(r"[^A-Za-z0-9._-]+", "_", self.label).strip("_") or "policy"


def _saved_kind(path: Path) -> str | None:
    """``"sb3"``, ``"rl-zoo3"``, ``"sb3-zip"`` or ``None``, from the files alone (nothing is loaded)."""
    try:
        runs = importlib.import_module("mobman.training.runs")
    except ImportError:
        return "sb3" if path.is_dir() else None
    return runs.saved_policy_kind(path)


def saved_fingerprint(kind: str, source: str | Path) -> str | None:
    """The fingerprint of the model a saved policy loads (``mobman.training.runs.saved_model_fingerprint``).

    ``None`` where it cannot be had (no model there yet, or no training
    package): :func:`build_policy` then names what is missing.
    """
    try:
        runs = importlib.import_module("mobman.training.runs")
    except ImportError:
        return None
    try:
        return runs.saved_model_fingerprint(kind, source)
    except (ValueError, OSError):
        return None


def parse_policy(text: str, label: str | None = None, sample_actions: bool = False) -> PolicySpec:
    """Turn a ``--policy`` value into a spec: a controller name, a saved run directory or an SB3 ``.zip``.

    Saved policies are a ``mobman-train`` run directory (kind ``"sb3"``,
    label ``sb3:<folder>``), an rl-zoo3 run directory (``"rl-zoo3"``,
    ``rl-zoo3:<folder>``) or a bare SB3 model file (``"sb3-zip"``,
    ``sb3-zip:<file stem>``).  With ``sample_actions`` (``--stochastic``),
    ``text`` must be a saved policy; its label ends in ``:sampled``.

    Raises
    ------
    PolicyError
        If ``text`` is neither a controller name nor a saved policy, or is a
        controller name with ``sample_actions``.
    """
    if text in CONTROLLER_NAMES:
        if sample_actions:
            raise PolicyError(f"policy {text!r} is a deterministic controller; sampled actions need a saved run")
        return PolicySpec(label or text, "controller", text)
    path = Path(text).expanduser()
    if path.exists():
        kind = _saved_kind(path)
        if kind is None and path.is_dir():
            kind = "sb3"  # build_policy names what the directory lacks
        if kind is None:
            raise PolicyError(
                f"policy {text!r} is a file but not an SB3 model (.zip); a saved policy is a run directory "
                "(mobman-train's --out or an rl-zoo3 log folder) or an SB3 .zip"
            )
        resolved = path.resolve()
        name = f"{kind}:{resolved.stem if kind == 'sb3-zip' else resolved.name}"
        fingerprint = saved_fingerprint(kind, resolved)
        if sample_actions:
            params = {"sample_actions": True}
            return PolicySpec(label or f"{name}:sampled", kind, str(resolved), params, fingerprint)
        return PolicySpec(label or name, kind, str(resolved), fingerprint=fingerprint)
    if os.sep in text or text.startswith(".") or text.endswith(".zip"):
        raise PolicyError(f"policy {text!r}: no such run directory or model file")
    names = ", ".join(CONTROLLER_NAMES)
    raise PolicyError(f"unknown policy {text!r}; expected one of {names}, a saved run directory or an SB3 .zip")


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
    if spec.kind in SAVED_KINDS:
        try:
            runs = importlib.import_module("mobman.training.runs")
        except ImportError:
            raise PolicyError(
                f"policy {spec.source!r} is a saved policy, but loading one needs mobman.training.runs, "
                "which this installation does not provide"
            ) from None
        if spec.kind == "sb3" and not runs.is_run_dir(spec.source):
            raise PolicyError(f"policy {spec.source!r}: the directory holds no saved model")
        if spec.fingerprint is not None:
            now = saved_fingerprint(spec.kind, spec.source)
            if now != spec.fingerprint:
                raise PolicyError(
                    f"policy {spec.source!r}: its model has changed since this evaluation began (fingerprint "
                    f"{spec.fingerprint}, now {now}): a run still training, or retrained; score it again when it "
                    "has finished"
                )
        loader = {"sb3": runs.load_policy, "sb3-zip": runs.load_zip_policy, "rl-zoo3": runs.load_zoo_policy}
        params = dict(spec.params)
        batched = params.pop("batched", False)
        try:
            policy = loader[spec.kind](spec.source, env_id, env=env, **params)
            if batched:
                policy.take_batches()
            return policy
        except (ValueError, FileNotFoundError, TypeError) as error:
            raise PolicyError(f"policy {spec.source!r}: {error}") from None
    module_name, _, attribute = spec.source.partition(":")
    try:
        factory = getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError, ValueError):
        raise PolicyError(f"policy factory {spec.source!r} cannot be imported") from None
    return factory(env, **spec.params)


def spec_predicts_batches(spec: PolicySpec) -> bool | None:
    """Whether the policy of ``spec`` is stepped as a batch, as far as the recipe tells (``None``: build it to see).

    Controllers are, saved policies are where their spec asks for it
    (``params["batched"]``, :func:`batch_models`); a factory's policy
    decides by its attribute.
    """
    if spec.kind == "controller":
        return True
    if spec.kind in SAVED_KINDS:
        return bool(spec.params.get("batched"))
    return None


def batch_models(specs: Sequence[PolicySpec]) -> list[PolicySpec]:
    """``specs`` with every saved policy asked to take batches (``mobman-eval --batch-models``), sampled ones too."""
    return [
        replace(spec, params={**spec.params, "batched": True}) if spec.kind in SAVED_KINDS else spec for spec in specs
    ]


def predicts_batches(policy: Any) -> bool:
    """Whether ``policy`` can be stepped as a batch with records equal to one episode at a time.

    True for the scripted controllers (each row computed alone, per-row
    state reset by ``episode_start``) and for any policy whose attribute
    ``predicts_batches`` is ``True``.

    Saved SB3 models are not batched by default: torch computes a batch of
    observations with a matrix product whose sums round differently from
    those of one observation (measured with torch 2.13 on CPU: actions
    differ by about one float32 ulp, 1e-9 to 1e-7), so a batch's records
    would not equal those of one episode at a time.  A spec that asks for
    batches (``mobman-eval --batch-models``, for thousands of starts) gets
    them: its records are then those of the batched forward passes, the same
    for the same command, within about one float32 ulp per action of one
    episode at a time.  Sampled actions batch the same way: each row draws
    its noise from its own episode's generator
    (:mod:`mobman.training.sampling`), so a row's draws are those of its
    episode alone and only the forward pass's rounding differs.
    """
    declared = getattr(policy, "predicts_batches", None)
    if isinstance(declared, bool):
        return declared
    try:
        base = importlib.import_module("mobman.controllers.base")
    except ImportError:
        return False
    return isinstance(policy, base.ScriptedPolicy)


def describer(policy: Any):
    """``policy.describe`` if the policy reports modes, else ``None``."""
    describe = getattr(policy, "describe", None)
    return describe if callable(describe) else None


def batch_describer(policy: Any):
    """A batch's mode reports: ``policy.mode_codes`` (codes into a table of reports), else :func:`describer`."""
    codes = getattr(policy, "mode_codes", None)
    return codes if callable(codes) else describer(policy)
