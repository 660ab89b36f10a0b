"""Scripted controllers with Stable-Baselines3's ``predict`` contract.

``make(name, env, **params)`` builds any of them for an env, reading the robot
description from ``env.unwrapped.robot`` and the control period from
``env.unwrapped.dt``:

=================  ==============================================================
name               controller
=================  ==============================================================
``hybrid``         the switched controller, designed variant (always returns to e)
``hybrid-paper``   the same with the paper's literal m and p laws and guards
``pinv``           pseudo-inverse resolved rate, no switching
``dls``            damped least squares (manipulability-adaptive by default)
``wln``            weighted least norm joint-limit avoidance (Chan & Dubey)
=================  ==============================================================

``PAPER_EXAMPLE`` holds the parameters of the paper's Section V example
(``rho' = 4``, ``rho = 5``, ``u_v^e = u_omega^e = 0``).
"""

from __future__ import annotations

from typing import Any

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


def make(name: str, env, **params: Any) -> ScriptedPolicy:
    """Build controller ``name`` for ``env`` (a Gymnasium env, wrapped or not).

    Parameters
    ----------
    name:
        One of ``hybrid``, ``hybrid-paper``, ``pinv``, ``dls``, ``wln``.
    env:
        The env whose ``unwrapped.robot`` and ``unwrapped.dt`` the controller models.
    **params:
        Controller parameters (for the hybrid controller: fields of
        :class:`HybridParameters`, completed by :func:`derive_parameters`).
    """
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; choose one of {sorted(CONTROLLERS)}")
    unwrapped = getattr(env, "unwrapped", env)
    robot = getattr(unwrapped, "robot", None)
    if robot is None:
        raise ValueError(f"env {env!r} has no robot description (env.unwrapped.robot)")
    dt = unwrapped.dt
    task = getattr(unwrapped, "task", None)
    params.setdefault("path_following", getattr(task, "name", "reach") == "path")
    if name.startswith("hybrid"):
        if name == "hybrid-paper":
            if params.get("variant", "paper") != "paper":
                raise ValueError(f"'hybrid-paper' fixes variant='paper', got variant={params['variant']!r}")
            params = {"variant": "paper", **params}
        params.setdefault("rho", getattr(unwrapped, "rho", 5.0))
        params.setdefault("eps_e", getattr(unwrapped, "epsilon", 0.1))
        return HybridController(robot, dt, **params)
    return CONTROLLERS[name](robot, dt, **params)


__all__ = [
    "ALLOWED_SWITCHES",
    "CONTROLLERS",
    "MODES",
    "PAPER_EXAMPLE",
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
