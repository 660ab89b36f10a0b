r"""A Lagrangian penalty on ``info["cost"]`` that adapts toward a cost budget (the PPO-Lagrangian idea).

The constrained problem is

.. math::

    \max_\pi \; E[\textstyle\sum_t r_t] \quad \text{s.t.} \quad E[\bar c] \le b,

with :math:`\bar c` the mean per-step cost of an episode (the share of its
steps on which ``||J^dagger|| > rho`` or ``d(q, F^c) < epsilon``) and
:math:`b` the budget.  Its Lagrangian relaxation trains on
:math:`r_t - \lambda c_t` and does projected gradient ascent on the
multiplier,

.. math::

    \lambda \leftarrow \max\big(0, \min(\lambda_{max}, \lambda + \eta\,(\hat c - b))\big),

where :math:`\hat c` is the mean of :math:`\bar c` over the episodes that
ended since the previous update.  :class:`LagrangianPenalty` is a VecEnv
wrapper: it sits under ``VecNormalize`` (so the penalised reward is what gets
normalised) and works with any SB3 algorithm whose rewards are not relabelled
(not with HER, which recomputes rewards from ``compute_reward``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper


def check_settings(
    budget: float, multiplier_lr: float, initial_multiplier: float, max_multiplier: float, update_interval: int
) -> None:
    """Validate the options of :class:`LagrangianPenalty`.

    Raises
    ------
    ValueError
        Naming the first option out of range.
    """
    for name, value, low, high in (
        ("budget", budget, 0.0, 1.0),
        ("multiplier_lr", multiplier_lr, 0.0, math.inf),
        ("max_multiplier", max_multiplier, 0.0, math.inf),
        ("initial_multiplier", initial_multiplier, 0.0, max_multiplier),
    ):
        if isinstance(value, bool) or not (
            isinstance(value, (int, float)) and math.isfinite(value) and low <= value <= high
        ):
            raise ValueError(f"{name} must be a number in [{low}, {high}], got {value!r}")
    if isinstance(update_interval, bool) or not (isinstance(update_interval, int) and update_interval >= 1):
        raise ValueError(f"update_interval must be a positive integer, got {update_interval!r}")


class LagrangianPenalty(VecEnvWrapper):
    """Subtract ``lambda * info["cost"]`` from every reward and adapt ``lambda`` toward a cost budget.

    Parameters
    ----------
    venv:
        The vectorised env; each step's ``info`` must carry ``"cost"``.
    budget:
        Target mean per-step cost of an episode, in ``[0, 1]``.
    multiplier_lr:
        Step size ``eta`` of the multiplier update.
    initial_multiplier:
        ``lambda`` at the start [reward units per unit cost].
    max_multiplier:
        Upper clip of ``lambda``.
    update_interval:
        Env steps (summed over the envs) between multiplier updates; an update
        with no finished episode keeps ``lambda``.

    Attributes
    ----------
    multiplier:
        The current ``lambda``.
    last_episode_cost:
        The :math:`\\hat c` of the latest update (NaN before the first).
    """

    def __init__(
        self,
        venv: VecEnv,
        budget: float,
        multiplier_lr: float = 0.05,
        initial_multiplier: float = 0.0,
        max_multiplier: float = 100.0,
        update_interval: int = 2048,
    ) -> None:
        check_settings(budget, multiplier_lr, initial_multiplier, max_multiplier, update_interval)
        super().__init__(venv)
        self.budget = float(budget)
        self.multiplier_lr = float(multiplier_lr)
        self.multiplier = float(initial_multiplier)
        self.max_multiplier = float(max_multiplier)
        self.update_interval = int(update_interval)
        self.last_episode_cost = math.nan
        self._episode_cost = np.zeros(self.num_envs)
        self._episode_length = np.zeros(self.num_envs)
        self._finished: list[float] = []
        self._steps_since_update = 0

    def reset(self):
        self._episode_cost[:] = 0.0
        self._episode_length[:] = 0.0
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        costs = np.array([float(info.get("cost", 0.0)) for info in infos])
        penalised = rewards - self.multiplier * costs
        self._episode_cost += costs
        self._episode_length += 1.0
        for index in np.flatnonzero(dones):
            self._finished.append(self._episode_cost[index] / self._episode_length[index])
            self._episode_cost[index] = 0.0
            self._episode_length[index] = 0.0
        for info, cost in zip(infos, costs, strict=True):
            info["lagrangian_penalty"] = -self.multiplier * cost
        self._steps_since_update += self.num_envs
        if self._steps_since_update >= self.update_interval:
            self.update_multiplier()
        return obs, penalised.astype(rewards.dtype), dones, infos

    def update_multiplier(self) -> None:
        """One projected ascent step on ``lambda`` from the episodes finished since the last update."""
        self._steps_since_update = 0
        if not self._finished:
            return
        self.last_episode_cost = float(np.mean(self._finished))
        self._finished.clear()
        step = self.multiplier_lr * (self.last_episode_cost - self.budget)
        self.multiplier = min(self.max_multiplier, max(0.0, self.multiplier + step))

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint stores to continue the adaptation exactly."""
        return {
            "multiplier": self.multiplier,
            "last_episode_cost": self.last_episode_cost,
            "finished": list(self._finished),
            "steps_since_update": self._steps_since_update,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the episodes in progress restart from a reset)."""
        self.multiplier = float(state["multiplier"])
        self.last_episode_cost = float(state["last_episode_cost"])
        self._finished = [float(c) for c in state["finished"]]
        self._steps_since_update = int(state["steps_since_update"])


def find_lagrangian(venv: VecEnv) -> LagrangianPenalty | None:
    """The :class:`LagrangianPenalty` inside a stack of VecEnv wrappers, if any."""
    while venv is not None:
        if isinstance(venv, LagrangianPenalty):
            return venv
        venv = getattr(venv, "venv", None)
    return None
