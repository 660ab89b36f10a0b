"""The policy protocol shared by every scripted controller.

Each controller follows Stable-Baselines3's ``PolicyPredictor`` contract::

    action, state = policy.predict(observation, state=None, episode_start=None, deterministic=True)

so :func:`stable_baselines3.common.evaluation.evaluate_policy` runs it
unchanged.  A controller with discrete modes (the hybrid automaton) keeps them
in ``state`` exactly as a recurrent policy keeps its hidden state: an array of
shape ``(n_envs, STATE_SIZE)`` that is reset where ``episode_start`` is true.

Controllers compute physical inputs ``u = [u_v, u_omega, u_q1 .. u_qn]`` and
return normalised actions ``u / input_bounds``.  When ``u`` exceeds a bound
the whole vector is scaled down by one factor (never clipped per channel), so
linear constraints on ``u`` -- such as ``u_e = 0`` in modes m and p -- and
the direction of the end-effector velocity survive saturation, and the
scaling stays continuous.

What a controller reads: the observation (platform pose, ``q``, set-point;
see :mod:`mobman.envs.observation`) plus the robot description (kinematics,
feasible set, ``q*``, input bounds) and the env's control period ``dt``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from mobman.envs import observation as layout
from mobman.envs.robot import RobotDescription, check_flag, check_number

#: Batches of at least this many observations go through the compiled loops of
#: :mod:`mobman.controllers.batched`; smaller ones, and one observation, row by row in Python.
BATCH_THRESHOLD = 16


def bound_factor(u, count: int, bounds) -> float:
    """``min(1, min_i U_i / |u_i|)`` over the first ``count`` inputs [-]."""
    factor = 1.0
    for i in range(count):
        magnitude = abs(u[i])
        if magnitude * factor > bounds[i]:
            factor = bounds[i] / magnitude
    return factor


def scale_into(u, count: int, bounds) -> None:
    """Scale the first ``count`` inputs of ``u`` in place by :func:`bound_factor`."""
    factor = bound_factor(u, count, bounds)
    if factor < 1.0:
        for i in range(count):
            u[i] = u[i] * factor


def normalise_into(action, u, bounds) -> None:
    """``action_i = clip(u_i / U_i, -1, 1)`` for every bounded input."""
    for i in range(len(bounds)):
        ratio = u[i] / bounds[i]
        ratio = ratio if ratio > -1.0 else -1.0
        action[i] = ratio if ratio < 1.0 else 1.0


def decode_row(observation, goal, n: int, goal_conditioned: bool, path: bool, q) -> tuple:
    """What the laws read from one observation row (layout in :mod:`mobman.envs.observation`); fills ``q``.

    ``goal`` is the row's ``desired_goal`` when ``goal_conditioned`` (else
    unread).  Returns ``(x, y, theta, goal_x, goal_y, velocity_x,
    velocity_y)``; the reference velocity is ``(0, 0)`` unless ``path``.
    """
    for i in range(n):
        q[i] = float(observation[layout.Q_AT + i])
    theta = math.atan2(float(observation[layout.HEADING_AT + 1]), float(observation[layout.HEADING_AT]))
    if goal_conditioned:
        goal_x, goal_y = float(goal[0]), float(goal[1])
    else:
        goal_x, goal_y = float(observation[layout.GOAL_AT + n]), float(observation[layout.GOAL_AT + 1 + n])
    velocity_x = velocity_y = 0.0
    if path:
        velocity_x = float(observation[layout.VELOCITY_AT + n])
        velocity_y = float(observation[layout.VELOCITY_AT + 1 + n])
    return float(observation[0]), float(observation[1]), theta, goal_x, goal_y, velocity_x, velocity_y


def scale_to_bounds(u: list[float], bounds: tuple[float, ...]) -> list[float]:
    """Scale the whole input vector by ``min(1, min_i U_i / |u_i|)`` [same units as ``u``]."""
    factor = bound_factor(u, min(len(u), len(bounds)), bounds)
    if factor < 1.0:
        return [value * factor for value in u]
    return u


class ModeCodes(NamedTuple):
    """Mode reports of a batch of rows: row ``k`` reports ``reports[codes[k]]`` (:meth:`ScriptedPolicy.describe`)."""

    codes: np.ndarray  # (rows,) integers
    reports: tuple[dict[str, Any], ...]


class ScriptedPolicy:
    """Base class: batching, episode starts, normalisation and the mode report.

    Parameters
    ----------
    robot:
        The robot description the controller models.
    dt:
        Control period of the env [s].
    path_following:
        The env follows a path: :meth:`control` appends the path rate
        ``s' / path_speed`` in ``[0, 1]`` to the inputs.

    Subclasses implement :meth:`control` (one env, physical units) and may
    override :meth:`initial_state` / :meth:`describe_one`.

    Attributes
    ----------
    observation_source:
        ``None`` (``predict`` reads the observations it is given), or a
        callable that maps each observation given to ``predict`` to the raw
        env observation behind it; :func:`mobman.controllers.make` sets it
        for an env whose observations are normalised (SB3's ``VecNormalize``),
        since the control laws need positions and angles in their own units.
    """

    #: Width of one env's row of the ``state`` array.
    STATE_SIZE = 1
    name = "scripted"

    def __init__(self, robot: RobotDescription, dt: float, path_following: bool = False) -> None:
        self.dt = check_number("dt", dt)
        self.robot = robot
        self.n = robot.n
        self.kinematics = robot.kinematics
        self.feasible_set = robot.feasible_set
        self.path_following = check_flag("path_following", path_following)
        # path following: the path rate in [0, 1] rides along as a last input with bound 1, so
        # saturation scales it with the rest
        self.bounds = tuple(float(b) for b in robot.input_bounds) + ((1.0,) if path_following else ())
        self.observation_source: Callable[[Any], Any] | None = None

    # ------------------------------------------------------------ protocol
    def predict(
        self,
        observation: np.ndarray | Mapping[str, np.ndarray],
        state: np.ndarray | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Actions for one observation or a batch, SB3-style.

        Parameters
        ----------
        observation:
            Flat observation ``(14 + n,)`` or batch ``(n_envs, 14 + n)``, or a
            goal-conditioned dict (entries with or without a batch axis);
            first passed through :attr:`observation_source` when one is set.
        state:
            ``(n_envs, STATE_SIZE)`` from the previous call, or ``None``.
        episode_start:
            ``(n_envs,)`` booleans; rows where true are reset.
        deterministic:
            Ignored (the controllers are deterministic).

        A batch of :data:`BATCH_THRESHOLD` rows or more runs the compiled
        loops of :mod:`mobman.controllers.batched` (the same kernels; each row
        equals a ``predict`` of that row alone), a smaller one and a single
        observation the kernels in Python, row by row.  A 2-D batch whose rows
        have the wrong length raises ``ValueError`` naming its shape.

        Returns
        -------
        action : np.ndarray
            Normalised actions in ``[-1, 1]``, shape ``(2 + n,)`` or ``(n_envs, 2 + n)``.
        state : np.ndarray
            The updated discrete state, shape ``(n_envs, STATE_SIZE)``.
        """
        if self.observation_source is not None:
            observation = self.observation_source(observation)
        if isinstance(observation, np.ndarray) and observation.ndim == 1:
            observations, single = [observation], True
        else:
            batch = self._batch(observation)
            if batch is not None:
                return self._predict_batch(batch, state, episode_start)
            observations, single = self._split(observation)
        count = len(observations)
        if state is None:
            state = np.tile(self.initial_state(), (count, 1))
            fresh = [True] * count
        else:
            state = np.array(state, dtype=float)
            if state.shape != (count, self.STATE_SIZE):
                raise ValueError(f"state must have shape ({count}, {self.STATE_SIZE}), got {state.shape}")
            fresh = [False] * count
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1).tolist()
            if len(starts) != count:
                raise ValueError(f"episode_start must have {count} entries, got {len(starts)}")
            fresh = [a or b for a, b in zip(fresh, starts)]
        rows = [self._act(obs, state[k], fresh[k]) for k, obs in enumerate(observations)]
        actions = np.array(rows, dtype=np.float32)
        return (actions[0] if single else actions), state

    def _predict_batch(self, batch, state, episode_start) -> tuple[np.ndarray, np.ndarray]:
        """``predict`` on a batch through the compiled loops (:mod:`mobman.controllers.batched`), else row by row."""
        from mobman.controllers import batched

        observations, goals, goal_conditioned = batch
        count = len(observations)
        if state is None:
            state = np.tile(self.initial_state(), (count, 1))
            fresh = np.ones(count, dtype=np.bool_)
        else:
            state = np.array(state, dtype=float)
            if state.shape != (count, self.STATE_SIZE):
                raise ValueError(f"state must have shape ({count}, {self.STATE_SIZE}), got {state.shape}")
            fresh = np.zeros(count, dtype=np.bool_)
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
            if len(starts) != count:
                raise ValueError(f"episode_start must have {count} entries, got {len(starts)}")
            fresh |= starts
        actions = batched.predict_rows(self, observations, goals, goal_conditioned, state, fresh)
        if actions is None:  # not compiled for this controller or this F: one row at a time
            rows = (
                [{"observation": row, "desired_goal": goal} for row, goal in zip(observations, goals)]
                if goal_conditioned
                else list(observations)
            )
            actions = np.array([self._act(row, state[k], bool(fresh[k])) for k, row in enumerate(rows)])
            actions = actions.astype(np.float32)
        return actions, state

    def _act(self, observation, row: np.ndarray, fresh: bool) -> list[float]:
        """The normalised action for one observation; updates its state ``row``."""
        bounds = self.bounds
        decoded = layout.decode(observation, self.n)
        if fresh:
            row[:] = self.initial_state()
        u = self.control(decoded, row, fresh)
        scale_into(u, len(bounds), bounds)
        action = [0.0] * len(bounds)
        normalise_into(action, u, bounds)
        return action

    def _batch(self, observation) -> tuple[np.ndarray, np.ndarray, bool] | None:
        """``(rows, goals, goal_conditioned)`` of a finite 2-D batch of :data:`BATCH_THRESHOLD` rows or more.

        The rows and goals come as C-contiguous float64; any other input gives ``None``.

        Raises ``ValueError`` naming the shape of a 2-D batch whose rows are
        not observations of this robot.
        """
        n = self.n
        try:
            if isinstance(observation, Mapping):
                rows = np.asarray(observation["observation"], dtype=float)
                goals = np.asarray(observation["desired_goal"], dtype=float)
            else:
                rows = goals = np.asarray(observation, dtype=float)
        except (TypeError, ValueError, KeyError):
            return None  # the row-by-row path says what is wrong
        if rows.ndim != 2:
            return None
        goal_conditioned = isinstance(observation, Mapping)
        if goal_conditioned:
            if rows.shape[1] != layout.goal_conditioned_size(n) or goals.shape != (rows.shape[0], 2):
                raise ValueError(
                    f"goal-conditioned observation must have 'observation' of shape (n_envs, "
                    f"{layout.goal_conditioned_size(n)}) and 'desired_goal' of shape (n_envs, 2) for n={n} joints, "
                    f"got {rows.shape} and {goals.shape}"
                )
        elif rows.shape[1] not in layout.flat_layouts(n):
            shapes = layout.flat_shapes(n).replace("(", "(n_envs, ").replace(",)", ")")
            raise ValueError(f"observation must have shape {shapes} for n={n} joints, got {rows.shape}")
        if len(rows) < BATCH_THRESHOLD or not (np.isfinite(rows).all() and np.isfinite(goals).all()):
            return None  # the row-by-row path, which names a row that is not finite
        return np.ascontiguousarray(rows), np.ascontiguousarray(goals), goal_conditioned

    def describe(self, state: np.ndarray | None) -> list[dict[str, Any]]:
        """Per-env mode report: ``mode`` (str or None), ``task_space`` (bool), ``transition`` ((from, to) or None)."""
        if state is None:
            return [self.describe_one(self.initial_state())]
        rows = np.asarray(state, dtype=float).reshape(-1, self.STATE_SIZE).tolist()
        return [self.describe_one(row) for row in rows]

    def mode_codes(self, state: np.ndarray | None) -> ModeCodes:
        """:meth:`describe` of a batch as codes: row ``k`` reports ``reports[codes[k]]``.

        The same reports as :meth:`describe`, without a dict per row: a
        batched run records every row's report at every step.  This default
        describes each distinct row of ``state`` once; a controller whose
        state has a column that differs from row to row (a clock) overrides
        it with codes computed from the columns that decide the report.
        """
        if state is None:
            return ModeCodes(np.zeros(1, dtype=np.intp), (self.describe_one(self.initial_state()),))
        rows = np.asarray(state, dtype=float).reshape(-1, self.STATE_SIZE)
        distinct, codes = np.unique(rows, axis=0, return_inverse=True)
        return ModeCodes(codes.reshape(-1).astype(np.intp), tuple(self.describe_one(row) for row in distinct))

    # ------------------------------------------------------------- hooks
    def initial_state(self) -> np.ndarray:
        return np.zeros(self.STATE_SIZE)

    def describe_one(self, row: Sequence[float] | np.ndarray) -> dict[str, Any]:
        return {"mode": None, "task_space": True, "transition": None}

    def control(self, obs: layout.DecodedObservation, row: np.ndarray, episode_start: bool) -> list[float]:
        """Physical inputs ``[u_v, u_omega, u_q1 .. u_qn]`` for one env; may update ``row`` in place."""
        raise NotImplementedError

    # ------------------------------------------------------------ helpers
    def _split(self, observation) -> tuple[list, bool]:
        if isinstance(observation, Mapping):
            vector = np.asarray(observation["observation"])
            if vector.ndim == 1:
                return [observation], True
            keys = ("observation", "achieved_goal", "desired_goal")
            batch = [{key: np.asarray(observation[key])[k] for key in keys} for k in range(vector.shape[0])]
            return batch, False
        try:
            array = np.asarray(observation, dtype=float)
        except (TypeError, ValueError):
            raise layout.not_numbers(observation) from None
        if array.ndim == 1:
            return [array], True
        if array.ndim == 2:
            return list(array), False
        raise ValueError(f"observation must have 1 or 2 dimensions, got shape {array.shape}")
