r"""Lagrangian penalties on the costs in ``info`` that adapt toward cost budgets (the PPO-Lagrangian idea).

The constrained problem is

.. math::

    \max_\pi \; E[\textstyle\sum_t r_t] \quad \text{s.t.} \quad E[\bar c_k] \le b_k \text{ for each } k,

with :math:`\bar c_k` the mean per-step cost ``info[k]`` of an episode and
:math:`b_k` its budget.  A budget given as one number constrains
``info["cost"]`` (the share of steps on which ``||J^dagger|| > rho`` or
``d(q, F^c) < epsilon``); a mapping such as ``{"cost_singularity": 0.01,
"cost_joint_limit": 0.0}`` constrains each named cost on its own, so a
singular arm and a joint at its limit are priced separately.  The
Lagrangian relaxation trains on :math:`r_t - \sum_k \lambda_k c_{k,t}` and
does projected gradient ascent on each multiplier,

.. math::

    \lambda_k \leftarrow \max\big(0, \min(\lambda_{max}, \lambda_k + \eta\,(\hat c_k - b_k))\big),

where :math:`\hat c_k` is the mean of :math:`\bar c_k` over the episodes
that ended since the previous update.  :class:`LagrangianPenalty` is a
VecEnv wrapper: it sits under ``VecNormalize`` (so the penalised reward is
what gets normalised) and works with any SB3 algorithm whose rewards are not
relabelled (not with HER, which recomputes rewards from ``compute_reward``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from mobman.envs.arguments import parse_assignments, parse_value
from mobman.eval.storage import decode_float

#: The ``info`` key that a budget given as one number constrains.
COST_KEY = "cost"


def parse_budget(text: str) -> float | dict[str, float]:
    """``--lagrangian-budget`` text: ``0.05`` (for ``info["cost"]``) or ``key=budget,...`` (one per ``info`` key).

    Values are read as every mobman option reads them
    (:func:`~mobman.envs.arguments.parse_value`) and checked by
    :func:`budgets_of`; e.g. ``"cost_singularity=0.01,cost_joint_limit=0"``
    gives ``{"cost_singularity": 0.01, "cost_joint_limit": 0.0}`` and ``"0.05"``
    gives ``0.05``: what :class:`LagrangianPenalty` takes as ``budget``.

    Raises
    ------
    ValueError
        On an item without ``=`` or with a key that is not a Python name, a
        key given twice, or a budget out of range (naming it).
    """
    if "=" not in text:
        value = parse_value(text)
        if isinstance(value, str):
            raise ValueError(f"budget must be a number in [0.0, 1.0] or key=budget,... per info key, got {text!r}")
    else:
        items = text.split(",")
        value = parse_assignments(items, "lagrangian budget")
        if len(value) != len(items):
            keys = [item.partition("=")[0].strip() for item in items]
            twice = next(key for key in keys if keys.count(key) > 1)
            raise ValueError(f"lagrangian budget: {twice!r} is given more than once in {text!r}")
    budgets = budgets_of(value)
    return budgets if isinstance(value, Mapping) else budgets[COST_KEY]


def budgets_of(budget: Any) -> dict[str, float]:
    """The budget of each constrained ``info`` key: ``{COST_KEY: b}`` for a number, else the mapping checked.

    ``budget`` may also be the text form of :func:`parse_budget`.

    Raises
    ------
    ValueError
        If ``budget`` is no number in ``[0, 1]``, or is an empty mapping, or
        one of its keys is not a non-empty string or its value no number in
        ``[0, 1]`` (naming the key and the value).
    """
    if isinstance(budget, str):
        budget = parse_budget(budget)
    if not isinstance(budget, Mapping):
        return {COST_KEY: _checked_number("budget", budget, 0.0, 1.0)}
    if not budget:
        raise ValueError("budget must be a number or a mapping of info keys to budgets, got an empty mapping")
    budgets = {}
    for key, value in budget.items():
        if not (isinstance(key, str) and key):
            raise ValueError(f"budget keys must be info keys (non-empty strings), got {key!r}")
        budgets[key] = _checked_number(f"budget of {key!r}", value, 0.0, 1.0)
    return budgets


def _checked_number(name: str, value: Any, low: float, high: float) -> float:
    if isinstance(value, bool) or not (
        isinstance(value, (int, float)) and math.isfinite(value) and low <= value <= high
    ):
        raise ValueError(f"{name} must be a number in [{low}, {high}], got {value!r}")
    return float(value)


def check_settings(
    budget: Any, multiplier_lr: float, initial_multiplier: float, max_multiplier: float, update_interval: int
) -> None:
    """Validate the options of :class:`LagrangianPenalty`.

    Raises
    ------
    ValueError
        Naming the first option out of range.
    """
    budgets_of(budget)
    _checked_number("multiplier_lr", multiplier_lr, 0.0, math.inf)
    _checked_number("max_multiplier", max_multiplier, 0.0, math.inf)
    _checked_number("initial_multiplier", initial_multiplier, 0.0, max_multiplier)
    if isinstance(update_interval, bool) or not (isinstance(update_interval, int) and update_interval >= 1):
        raise ValueError(f"update_interval must be a positive integer, got {update_interval!r}")


class LagrangianPenalty(VecEnvWrapper):
    """Subtract ``sum_k lambda_k * info[k]`` from every reward and adapt each ``lambda_k`` toward its budget.

    Parameters
    ----------
    venv:
        The vectorised env; each step's ``info`` must carry every budgeted key.
    budget:
        A number in ``[0, 1]``: the target mean per-step ``info["cost"]`` of
        an episode; or a mapping ``{info key: budget}``, one multiplier per
        key (see :func:`budgets_of`).
    multiplier_lr:
        Step size ``eta`` of the multiplier updates.
    initial_multiplier:
        Each ``lambda_k`` at the start [reward units per unit cost].
    max_multiplier:
        Upper clip of each ``lambda_k``.
    update_interval:
        Env steps (summed over the envs) between multiplier updates; an update
        with no finished episode keeps the multipliers.

    Attributes
    ----------
    budgets:
        ``{info key: budget}``.
    multipliers:
        ``{info key: lambda_k}``, the current multipliers.
    last_episode_costs:
        ``{info key: hat c_k}`` of the latest update (NaN before the first).

    Raises
    ------
    ValueError
        From :meth:`step_wait`, when a step's ``info`` lacks a budgeted key
        (before anything is counted): a missing cost is never taken for 0.
    """

    def __init__(
        self,
        venv: VecEnv,
        budget: Any,
        multiplier_lr: float = 0.05,
        initial_multiplier: float = 0.0,
        max_multiplier: float = 100.0,
        update_interval: int = 2048,
    ) -> None:
        check_settings(budget, multiplier_lr, initial_multiplier, max_multiplier, update_interval)
        super().__init__(venv)
        self.budgets = budgets_of(budget)
        self.keys = tuple(self.budgets)
        self.multiplier_lr = float(multiplier_lr)
        self.max_multiplier = float(max_multiplier)
        self.update_interval = int(update_interval)
        self.multipliers = {key: float(initial_multiplier) for key in self.keys}
        self.last_episode_costs = {key: math.nan for key in self.keys}
        self._episode_cost = np.zeros((self.num_envs, len(self.keys)))  # (n_envs, n_keys)
        self._episode_length = np.zeros(self.num_envs)
        self._finished: list[list[float]] = []  # per finished episode: its mean cost of each key
        self._steps_since_update = 0

    @property
    def multiplier(self) -> float:
        """The multiplier of the one budgeted key; with several keys, the largest of them."""
        return max(self.multipliers.values())

    @property
    def last_episode_cost(self) -> float:
        """The ``hat c`` of the one budgeted key; with several keys, the largest (NaN before the first update)."""
        known = [cost for cost in self.last_episode_costs.values() if not math.isnan(cost)]
        return max(known) if known else math.nan

    def log_values(self) -> dict[str, float]:
        """What to log under ``lagrangian/``: each multiplier and, once known, each ``hat c``.

        A budget on ``info["cost"]`` alone gives ``multiplier`` and
        ``episode_cost_rate``; with other or several keys each name gets its
        key appended (``multiplier/cost_singularity``).
        """
        single = self.keys == (COST_KEY,)
        values = {}
        for key in self.keys:
            suffix = "" if single else f"/{key}"
            values[f"multiplier{suffix}"] = self.multipliers[key]
            if not math.isnan(self.last_episode_costs[key]):
                values[f"episode_cost_rate{suffix}"] = self.last_episode_costs[key]
        return values

    def reset(self):
        self._episode_cost[:] = 0.0
        self._episode_length[:] = 0.0
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        costs = np.array([[self._cost(info, key) for key in self.keys] for info in infos])  # (n_envs, n_keys)
        penalties = costs @ np.array([self.multipliers[key] for key in self.keys])  # (n_envs,)
        self._episode_cost += costs
        self._episode_length += 1.0
        for index in np.flatnonzero(dones):
            self._finished.append((self._episode_cost[index] / self._episode_length[index]).tolist())
            self._episode_cost[index] = 0.0
            self._episode_length[index] = 0.0
        for info, penalty in zip(infos, penalties, strict=True):
            info["lagrangian_penalty"] = -float(penalty)
        self._steps_since_update += self.num_envs
        if self._steps_since_update >= self.update_interval:
            self.update_multiplier()
        return obs, (rewards - penalties).astype(rewards.dtype), dones, infos

    @staticmethod
    def _cost(info: dict[str, Any], key: str) -> float:
        if key not in info:
            raise ValueError(
                f"the Lagrangian penalty budgets info[{key!r}], which this step's info lacks (it has {sorted(info)})"
            )
        return float(info[key])

    def update_multiplier(self) -> None:
        """One projected ascent step on each ``lambda_k`` from the episodes finished since the last update."""
        self._steps_since_update = 0
        if not self._finished:
            return
        means = np.mean(np.array(self._finished), axis=0)  # (n_keys,)
        self._finished.clear()
        for key, mean in zip(self.keys, means.tolist(), strict=True):
            self.last_episode_costs[key] = mean
            step = self.multiplier_lr * (mean - self.budgets[key])
            self.multipliers[key] = min(self.max_multiplier, max(0.0, self.multipliers[key] + step))

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint stores to continue the adaptation exactly."""
        return {
            "multipliers": dict(self.multipliers),
            "last_episode_costs": dict(self.last_episode_costs),
            "finished": {key: [row[k] for row in self._finished] for k, key in enumerate(self.keys)},
            "steps_since_update": self._steps_since_update,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the episodes in progress restart from a reset).

        Also reads the one-multiplier form of checkpoints written before
        costs were budgeted per key (``multiplier``, ``last_episode_cost``)
        into a budget on ``info["cost"]``.

        Raises
        ------
        ValueError
            If the checkpoint's keys are not the budgeted ones; nothing is changed then.
        """
        if "multipliers" not in state:
            state = {
                "multipliers": {COST_KEY: state["multiplier"]},
                "last_episode_costs": {COST_KEY: state["last_episode_cost"]},
                "finished": {COST_KEY: state["finished"]},
                "steps_since_update": state["steps_since_update"],
            }
        wanted = set(self.keys)
        if not all(set(state[part]) == wanted for part in ("multipliers", "last_episode_costs", "finished")):
            raise ValueError(
                f"the checkpoint holds Lagrangian multipliers for {sorted(state['multipliers'])}, "
                f"but this run budgets {sorted(wanted)}"
            )
        columns = [[decode_float(cost) for cost in state["finished"][key]] for key in self.keys]
        if len({len(column) for column in columns}) != 1:
            raise ValueError(f"the checkpoint's finished episodes do not hold one cost per key of {list(self.keys)}")
        finished = [list(row) for row in zip(*columns)]
        self.multipliers = {key: decode_float(state["multipliers"][key]) for key in self.keys}
        # NaN (no episode finished before the first update) is stored as null by the checkpoint's strict JSON
        self.last_episode_costs = {key: decode_float(state["last_episode_costs"][key]) for key in self.keys}
        self._finished = finished
        self._steps_since_update = int(state["steps_since_update"])


def find_lagrangian(venv: VecEnv) -> LagrangianPenalty | None:
    """The :class:`LagrangianPenalty` inside a stack of VecEnv wrappers, if any."""
    layer: VecEnv | None = venv
    while layer is not None:
        if isinstance(layer, LagrangianPenalty):
            return layer
        layer = getattr(layer, "venv", None)
    return None
