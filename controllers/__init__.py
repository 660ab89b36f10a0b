"""Scripted controllers with Stable-Baselines3's ``predict`` contract.

``make(name, env, **params)`` builds any of them for an env, reading the robot
description from ``env.unwrapped.robot`` and the control period from
``env.unwrapped.dt`` (of the first env of a vectorised env):

=================  ==============================================================
name               controller
=================  ==============================================================
``hybrid``         the switched controller, designed variant (always returns to e)
``hybrid-paper``   the same with the paper's literal m and p laws and guards
``pinv``           pseudo-inverse resolved rate, no switching
``dls``            damped least squares (manipulability-adaptive by default)
``wln``            weighted least norm joint-limit avoidance (Chan & Dubey)
=================  ==============================================================

``predict`` takes one observation or a batch (one row per env, each row with
its own state).  A batch of ``BATCH_THRESHOLD`` rows or more
(:data:`mobman.controllers.base.BATCH_THRESHOLD`) runs the controllers' own
kernels compiled with numba (:mod:`mobman.controllers.batched`), and every row
equals a ``predict`` of that row alone; numba is imported at the first such
batch only.

``PAPER_EXAMPLE`` holds the parameters of the paper's Section V example
(``rho' = 4``, ``rho = 5``, ``u_v^e = u_omega^e = 0``).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from mobman.controllers.base import ScriptedPolicy, scale_to_bounds
from mobman.controllers.baselines import (
    DampedLeastSquaresController,
    PseudoInverseController,
    WeightedLeastNormController,
)
from mobman.controllers.hybrid import ALLOWED_SWITCHES, MODES, HybridController
from mobman.controllers.parameters import HybridParameters, derive_parameters, estimate_rates

CONTROLLERS = {
    "hybrid": HybridController,
    "hybrid-paper": HybridController,
    "pinv": PseudoInverseController,
    "dls": DampedLeastSquaresController,
    "wln": WeightedLeastNormController,
}

#: Section V of the paper: rho' = 4, rho = 5 and no platform inputs in e.
PAPER_EXAMPLE: dict[str, Any] = {"rho_prime": 4.0, "rho": 5.0, "platform_law": "none"}


_MISSING = object()


def make(name: str, env, **params: Any) -> ScriptedPolicy:
    """Build controller ``name`` for ``env``: a Gymnasium env or a vectorised one, wrapped or not.

    Parameters
    ----------
    name:
        One of ``hybrid``, ``hybrid-paper``, ``pinv``, ``dls``, ``wln``.
    env:
        The env whose ``unwrapped.robot`` and ``unwrapped.dt`` the controller
        models: a Gymnasium env, an SB3 ``VecEnv`` (``DummyVecEnv``,
        ``SubprocVecEnv``, possibly under ``VecNormalize``) or a Gymnasium
        ``SyncVectorEnv``.  A vectorised env is modelled by its first env
        (its envs must share the robot, ``dt``, ``rho`` and ``epsilon``), and
        ``predict`` then takes its batch of observations, one row per env.
    **params:
        Controller parameters (for the hybrid controller: fields of
        :class:`HybridParameters`, completed by :func:`derive_parameters`).

    Notes
    -----
    The control laws read positions and angles from the observation, so a
    normalised observation would steer the robot toward nowhere.  Built from
    an SB3 ``VecNormalize`` with ``norm_obs=True``, the controller reads the
    raw observations instead: each observation given to ``predict`` must be
    the one that ``VecNormalize`` returned last (as in the usual
    ``obs = venv.step(action)`` loop and in SB3's ``evaluate_policy``), and
    ``predict`` uses ``VecNormalize.get_original_obs()`` in its place; any
    other observation is refused with a ``ValueError``.  Gymnasium's
    ``NormalizeObservation`` wrappers (single or vector) keep no raw
    observation and are refused: build from, and act on, the env inside.

    Raises
    ------
    ValueError
        On an unknown ``name``, an env without a robot description, a
        vectorised env whose envs differ in what the controller models, an
        env whose observations are normalised beyond recovery, or an
        ``AsyncVectorEnv`` (build from a single env and pass its batches).
    """
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; choose one of {sorted(CONTROLLERS)}")
    read, observation_source = _model_source(env)
    robot = read("robot", None)
    if robot is None:
        raise ValueError(f"env {env!r} has no robot description (env.unwrapped.robot)")
    dt = read("dt", _MISSING)
    task_name = read("task", None, lambda task: getattr(task, "name", "reach"))
    params.setdefault("path_following", task_name == "path")
    if name.startswith("hybrid"):
        if name == "hybrid-paper":
            if params.get("variant", "paper") != "paper":
                raise ValueError(f"'hybrid-paper' fixes variant='paper', got variant={params['variant']!r}")
            params = {"variant": "paper", **params}
        params.setdefault("rho", read("rho", 5.0))
        params.setdefault("eps_e", read("epsilon", 0.1))
        controller: ScriptedPolicy = HybridController(robot, dt, **params)
    else:
        controller = CONTROLLERS[name](robot, dt, **params)
    controller.observation_source = observation_source
    return controller


def _model_source(env) -> tuple[Callable[..., Any], Callable[[Any], Any] | None]:
    """How to read an attribute of the (first) modelled env, and how to recover raw observations (``None``: raw)."""
    sb3_vec_env = sys.modules.get("stable_baselines3.common.vec_env")  # an SB3 VecEnv implies SB3 is imported
    if sb3_vec_env is not None and isinstance(env, sb3_vec_env.VecEnv):
        return _sb3_source(env, sb3_vec_env)
    if isinstance(env, gym.vector.VectorEnv):
        inner = env
        while isinstance(inner, gym.vector.VectorWrapper):
            if isinstance(inner, gym.wrappers.vector.NormalizeObservation):
                raise ValueError(
                    f"env {env!r} normalises its observations (NormalizeObservation), which a controller cannot "
                    "read: build the controller from the vector env inside it (its .env) and pass its observations"
                )
            inner = inner.env
        envs = getattr(inner, "envs", None)
        if not envs:
            raise ValueError(
                f"env {env!r} keeps its envs in other processes: build the controller from one env "
                "(gym.make with the same id and arguments); its predict takes the vector env's batches"
            )
        readers = [_model_source(member)[0] for member in envs]

        def read_all(attribute: str, default: Any) -> list[Any]:
            return [read(attribute, default) for read in readers]  # each env's own value, unviewed

        return _same_in_every_env(env, read_all), None
    layer = env
    while isinstance(layer, gym.Wrapper):
        if isinstance(layer, gym.wrappers.NormalizeObservation):
            raise ValueError(
                f"env {env!r} normalises its observations (NormalizeObservation), which a controller cannot read: "
                "build the controller from the env inside it (its .env) and pass that env's observations"
            )
        layer = layer.env
    unwrapped = getattr(env, "unwrapped", env)

    def read(attribute: str, default: Any, view: Callable[[Any], Any] = lambda value: value) -> Any:
        if default is _MISSING:
            return view(getattr(unwrapped, attribute))
        return view(getattr(unwrapped, attribute, default))

    return read, None


def _sb3_source(venv, sb3_vec_env) -> tuple[Callable[..., Any], Callable[[Any], Any] | None]:
    """:func:`_model_source` for an SB3 ``VecEnv``: attributes of env 0, raw observations from ``VecNormalize``."""
    observation_source = None
    if isinstance(venv, sb3_vec_env.VecNormalize) and venv.norm_obs:
        observation_source = OriginalObservations(venv)
    inner = getattr(venv, "venv", None) if observation_source is not None else venv
    while inner is not None:
        if isinstance(inner, sb3_vec_env.VecNormalize) and inner.norm_obs:
            raise ValueError(
                f"env {venv!r} has a VecNormalize with norm_obs=True below other wrappers, so the observations "
                "a controller would be given are normalised: build it from the VecNormalize itself or the raw env "
                "(its .venv) and pass that env's observations"
            )
        inner = getattr(inner, "venv", None)

    def read(attribute: str, default: Any) -> list[Any]:
        # has_attr first: a SubprocVecEnv worker asked for a missing attribute dies
        if not venv.has_attr(attribute):
            if default is _MISSING:
                raise ValueError(f"env {venv!r} has no attribute {attribute!r} in its envs")
            return [default]
        return venv.get_attr(attribute)

    return _same_in_every_env(venv, read), observation_source


def _same_in_every_env(env, read_all: Callable[[str, Any], list[Any]]) -> Callable[..., Any]:
    """A reader of one attribute from a reader of every env's, refusing envs that disagree.

    ``read(attribute, default, view)`` compares and returns ``view(value)``
    (the value itself by default), so that envs can agree on what is modelled
    -- a task's name -- without equal objects.
    """

    def read(attribute: str, default: Any, view: Callable[[Any], Any] = lambda value: value) -> Any:
        values = [view(value) for value in read_all(attribute, default)]
        if any(value != values[0] for value in values[1:]):
            raise ValueError(
                f"the envs of {env!r} differ in {attribute!r}, and a controller models one env: "
                "build one controller per env"
            )
        return values[0]

    return read


class OriginalObservations:
    """The raw observations behind what an SB3 ``VecNormalize`` returned last (see :func:`make`).

    Parameters
    ----------
    normalizer:
        The ``VecNormalize`` (``norm_obs=True``) whose observations are given to ``predict``.
    """

    def __init__(self, normalizer) -> None:
        self.normalizer = normalizer

    def __call__(self, observation: Any) -> Any:
        """``normalizer.get_original_obs()``, shaped as ``observation``, after checking that it normalises to it.

        Raises
        ------
        ValueError
            If ``observation`` is not what the ``VecNormalize`` returned last.
        """
        original = self.normalizer.get_original_obs()
        if isinstance(observation, Mapping):
            if not isinstance(original, Mapping) or set(observation) - set(original):
                self._refuse(observation)
            normalized = self.normalizer.normalize_obs(original)
            return {key: self._match(observation[key], original[key], normalized[key]) for key in observation}
        return self._match(observation, original, self.normalizer.normalize_obs(original))

    def _match(self, given: Any, original: Any, normalized: Any) -> np.ndarray:
        given_array = np.asarray(given, dtype=float)
        original_array, normalized_array = np.asarray(original), np.asarray(normalized, dtype=float)
        if original_array.size != given_array.size or not np.allclose(
            normalized_array.reshape(given_array.shape), given_array, rtol=0.0, atol=1e-6
        ):
            self._refuse(given)
        return original_array.reshape(given_array.shape)

    def _refuse(self, observation: Any) -> None:
        raise ValueError(
            "this controller reads the raw observations behind a VecNormalize, and the observation given to predict "
            f"is not the one that VecNormalize returned last: {observation!r}; pass the latest observation of "
            "the VecNormalize, or build the controller from the raw env (VecNormalize.venv) and pass its observations"
        )


__all__ = [
    "ALLOWED_SWITCHES",
    "CONTROLLERS",
    "MODES",
    "PAPER_EXAMPLE",
    "OriginalObservations",
    "DampedLeastSquaresController",
    "HybridController",
    "HybridParameters",
    "PseudoInverseController",
    "ScriptedPolicy",
    "WeightedLeastNormController",
    "derive_parameters",
    "estimate_rates",
    "make",
    "scale_to_bounds",
]
