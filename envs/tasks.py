"""Tasks: what the end effector must do, how it is rewarded and when it succeeds.

A task never imports a simulator or an env; the env hands it the quantities
it needs (end-effector position, first-joint position, the robot's reach).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from mobman.envs.robot import check_finite, check_number, format_value

REWARD_TYPES = ("dense", "progress", "sparse")
#: The integer a kernel reads for each reward type.
REWARD_CODES = {name: code for code, name in enumerate(REWARD_TYPES)}
_DENSE, _PROGRESS = REWARD_CODES["dense"], REWARD_CODES["progress"]


def reach_task_reward(reward_code: int, distance: float, previous_distance: float, tolerance: float) -> float:
    """The reach task's term of one step's reward (a kernel, compiled for the vector env as well).

    ``reward_code`` is :data:`REWARD_CODES` of ``dense`` (``-distance``),
    ``progress`` (``previous_distance - distance``) or ``sparse`` (``-1``
    until within ``tolerance``, then 0).
    """
    if reward_code == _DENSE:
        return -distance
    if reward_code == _PROGRESS:
        return previous_distance - distance
    return 0.0 if distance < tolerance else -1.0


def path_task_reward(advance: float, error: float, dt: float, tracking_weight: float) -> float:
    """The path task's term: ``advance - tracking_weight * error * dt`` [m] (a kernel)."""
    return advance - tracking_weight * error * dt


class StepRule(NamedTuple):
    """What one step's outcome depends on besides the state: the task's and the env's settings, as numbers."""

    path: bool  # a path-following task (else reach)
    reward_code: int  # REWARD_CODES of a reach task
    tolerance: float  # success tolerance [m]
    tracking_weight: float  # path task [1/s]
    rho: float
    epsilon: float
    singularity_penalty: float
    constraint_penalty: float
    terminate_on_success: bool
    terminate_on_violation: bool


def is_success(distance: float, tolerance: float, path: bool, arc: float, length: float) -> bool:
    """Within ``tolerance`` of the goal, and, following a path, at its end (a kernel)."""
    return distance < tolerance and (not path or arc >= length)


def step_outcome(rule, distance, previous_distance, jpinv, margin, advance, arc, length, dt):
    """One step's reward terms and flags from the new state (a kernel: the single and the vector env use it).

    Returns
    -------
    (reward_task, reward_singularity, reward_constraint, reward, singular, close, success, terminated)
        ``singular`` is ``||J^dagger|| > rho``, ``close`` is ``d(q, F^c) < epsilon``.
    """
    if rule.path:
        reward_task = path_task_reward(advance, distance, dt, rule.tracking_weight)
    else:
        reward_task = reach_task_reward(rule.reward_code, distance, previous_distance, rule.tolerance)
    singular = jpinv > rule.rho
    close = margin < rule.epsilon
    reward_singularity = -rule.singularity_penalty if singular else 0.0
    reward_constraint = -rule.constraint_penalty if close else 0.0
    reward = reward_task + reward_singularity + reward_constraint
    success = is_success(distance, rule.tolerance, rule.path, arc, length)
    terminated = (rule.terminate_on_success and success) or (rule.terminate_on_violation and margin < 0.0)
    return reward_task, reward_singularity, reward_constraint, reward, singular, close, success, terminated


def _penalty_terms(info, n_goals: int, rho: float, epsilon: float) -> tuple[np.ndarray, np.ndarray]:
    """Indicators ``||J^dagger|| > rho`` and ``d(q, F^c) < epsilon`` from one info dict or a batch of them."""
    if info is None:
        zeros = np.zeros(n_goals)
        return zeros, zeros
    if isinstance(info, Mapping):
        # one env's info, or a vector env's dict of arrays
        jpinv = np.asarray(info.get("jpinv_norm", 0.0), dtype=float).reshape(-1)
        margin = np.asarray(info.get("joint_margin", math.inf), dtype=float).reshape(-1)
        return (jpinv > rho).astype(float), (margin < epsilon).astype(float)
    else:
        infos = list(np.asarray(info, dtype=object).reshape(-1))
    jpinv = np.array([float(i.get("jpinv_norm", 0.0)) for i in infos])
    margin = np.array([float(i.get("joint_margin", math.inf)) for i in infos])
    return (jpinv > rho).astype(float), (margin < epsilon).astype(float)


class ConstrainedTask:
    """What every task shares: the success tolerance and the penalty terms of ``||J^dagger||`` and ``d(q, F^c)``.

    Parameters
    ----------
    success_tolerance:
        Distance counted as reached [m].
    singularity_penalty, constraint_penalty:
        Weights of ``1[||J^dagger|| > rho]`` and ``1[d(q, F^c) < epsilon]``.
    rho, epsilon:
        The thresholds of those penalties (and of the env's ``cost``).
    """

    name = "task"

    def __init__(
        self,
        success_tolerance: float = 0.05,
        singularity_penalty: float = 0.0,
        constraint_penalty: float = 0.0,
        rho: float = 5.0,
        epsilon: float = 0.1,
    ) -> None:
        self.success_tolerance = check_number("success_tolerance", success_tolerance, positive=True)
        self.singularity_penalty = check_number("singularity_penalty", singularity_penalty, positive=False)
        self.constraint_penalty = check_number("constraint_penalty", constraint_penalty, positive=False)
        self.rho = check_number("rho", rho, positive=True)
        self.epsilon = check_number("epsilon", epsilon, positive=False)


class ReachTask(ConstrainedTask):
    """Bring the end effector to a set-point in the plane.

    Parameters
    ----------
    reward_type:
        ``"dense"``: ``-||p_e - p*||`` per step; ``"progress"``: decrease of that
        distance over the step; ``"sparse"``: ``-1`` until within
        ``success_tolerance``, then 0.
    success_tolerance:
        Distance counted as reached [m].
    goal_distance:
        ``(r_min, r_max)`` [m]: the set-point is drawn uniformly (by area) in
        the annulus of these radii around the initial end effector ...
    min_goal_clearance:
        ... and at least ``reach + min_goal_clearance`` from the first joint
        (``None``: no such condition, the arm alone may reach it),
        so the arm alone cannot reach it and the platform must move [m].
    singularity_penalty, constraint_penalty:
        Weights of the penalty terms ``1[||J^dagger|| > rho]`` and
        ``1[d(q, F^c) < epsilon]``.
    rho, epsilon:
        The thresholds of those penalties (and of the env's ``cost``).
    """

    name = "reach"

    def __init__(
        self,
        reward_type: str = "dense",
        success_tolerance: float = 0.05,
        goal_distance: tuple[float, float] = (1.0, 4.0),
        min_goal_clearance: float | None = 0.1,
        singularity_penalty: float = 0.0,
        constraint_penalty: float = 0.0,
        rho: float = 5.0,
        epsilon: float = 0.1,
    ) -> None:
        if reward_type not in REWARD_TYPES:
            raise ValueError(f"reward_type must be one of {REWARD_TYPES}, got {reward_type!r}")
        super().__init__(success_tolerance, singularity_penalty, constraint_penalty, rho, epsilon)
        if not (isinstance(goal_distance, (Sequence, np.ndarray)) and len(goal_distance) == 2):
            raise ValueError(f"goal_distance must be a pair (r_min, r_max), got {format_value(goal_distance)}")
        r_min, r_max = (check_finite("goal_distance", v) for v in goal_distance)
        if not 0.0 <= r_min < r_max:
            raise ValueError(f"goal_distance must satisfy 0 <= r_min < r_max < inf, got {format_value(goal_distance)}")
        if min_goal_clearance is not None:
            min_goal_clearance = check_number("min_goal_clearance", min_goal_clearance, positive=False)
        self.reward_type = reward_type
        self.reward_code = REWARD_CODES[reward_type]
        self.goal_distance = (r_min, r_max)
        self.min_goal_clearance = min_goal_clearance

    def sample_goal(
        self, rng: np.random.Generator, ee_pos: np.ndarray, joint_pos: np.ndarray, reach: float, max_tries: int = 1000
    ) -> np.ndarray:
        """Draw a set-point, shape ``(2,)`` [m] (see the class docstring for the law)."""
        r_min, r_max = self.goal_distance
        ex, ey = float(ee_pos[0]), float(ee_pos[1])
        jx, jy = float(joint_pos[0]), float(joint_pos[1])
        clearance = self.min_goal_clearance
        for _ in range(max_tries):
            radius = math.sqrt(rng.uniform(r_min * r_min, r_max * r_max))
            angle = rng.uniform(-math.pi, math.pi)
            gx, gy = ex + radius * math.cos(angle), ey + radius * math.sin(angle)
            if clearance is None or math.hypot(gx - jx, gy - jy) >= reach + clearance:
                return np.array((gx, gy))
        raise ValueError(
            f"goal_distance={self.goal_distance} leaves no set-point farther than reach + clearance "
            f"({reach + self.min_goal_clearance:.3g} m) from the first joint"
        )

    def distance(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        """``||achieved - desired||`` along the last axis [m]."""
        delta = np.asarray(achieved_goal, dtype=float) - np.asarray(desired_goal, dtype=float)
        return np.sqrt(np.sum(delta * delta, axis=-1))

    def is_success(self, distance: float) -> bool:
        return distance < self.success_tolerance

    def task_reward(self, distance: float, previous_distance: float) -> float:
        """The task term of the reward for one step (:func:`reach_task_reward`)."""
        return reach_task_reward(self.reward_code, distance, previous_distance, self.success_tolerance)

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray | float:
        """Vectorised reward for HER relabelling (``dense`` and ``sparse`` only).

        Parameters
        ----------
        achieved_goal, desired_goal:
            Shapes ``(2,)`` or ``(batch, 2)``.
        info:
            One info dict or an array of them (penalty terms read
            ``jpinv_norm`` and ``joint_margin``); ``None`` drops the penalties.
        """
        if self.reward_type == "progress":
            raise ValueError("reward_type='progress' depends on the previous step and cannot be relabelled")
        distance = self.distance(achieved_goal, desired_goal)
        if self.reward_type == "dense":
            reward = -distance
        else:
            reward = -(distance >= self.success_tolerance).astype(float)
        singular, close = _penalty_terms(info, int(np.size(distance)), self.rho, self.epsilon)
        reward = (
            reward
            - self.singularity_penalty * singular.reshape(np.shape(distance))
            - (self.constraint_penalty * close.reshape(np.shape(distance)))
        )
        if np.ndim(reward) == 0:
            return float(reward)
        return reward


class PathTask(ConstrainedTask):
    """Follow a planar path with the end effector (Remark 3 of the paper).

    The reference point ``r(s)`` moves along the path by arc length ``s``.
    The policy sets the path rate with its last action channel:
    ``s' = max(0, a) * path_speed`` -- ``a <= 0`` holds the reference, as the
    hybrid controller does in modes m and p -- so the timing along the path
    is part of the policy.

    Parameters
    ----------
    path:
        A shape name (``"line"``, ``"circle"``, ``"figure_eight"``), a
        :class:`~mobman.envs.paths.Path` or way-points of shape ``(k, 2)``
        for a Catmull-Rom spline.
    path_speed:
        Nominal speed of the reference [m/s].
    success_tolerance:
        The path counts as completed when ``s`` reaches its end with the
        tracking error below this [m].
    start_offset:
        The path starts at a point drawn uniformly in the disk of this radius
        around the initial end effector, rotated uniformly [m].
    tracking_weight:
        Weight of the tracking error in the reward [1/s].
    singularity_penalty, constraint_penalty, rho, epsilon:
        As for :class:`ReachTask`.

    Reward per step: ``Delta s - tracking_weight * ||p_e - r(s)|| * dt``
    (metres of path covered, minus the tracking error integrated over the
    step), minus the penalties.
    """

    name = "path"

    def __init__(
        self,
        path="figure_eight",
        path_speed: float = 0.25,
        success_tolerance: float = 0.05,
        start_offset: float = 0.3,
        tracking_weight: float = 1.0,
        singularity_penalty: float = 0.0,
        constraint_penalty: float = 0.0,
        rho: float = 5.0,
        epsilon: float = 0.1,
    ) -> None:
        from mobman.envs.paths import make_path

        super().__init__(success_tolerance, singularity_penalty, constraint_penalty, rho, epsilon)
        self.path = make_path(path)
        self.path_speed = check_number("path_speed", path_speed, positive=True)
        self.start_offset = check_number("start_offset", start_offset, positive=False)
        self.tracking_weight = check_number("tracking_weight", tracking_weight, positive=False)

    def sample_placement(self, rng: np.random.Generator, ee_pos) -> tuple[np.ndarray, float]:
        """Origin (shape ``(2,)`` [m]) and angle [rad] of the path for a new episode."""
        radius = self.start_offset * math.sqrt(rng.uniform())
        bearing = rng.uniform(-math.pi, math.pi)
        origin = np.asarray(ee_pos, dtype=float) + radius * np.array((math.cos(bearing), math.sin(bearing)))
        return origin, float(rng.uniform(-math.pi, math.pi))

    def task_reward(self, advance: float, error: float, dt: float) -> float:
        """``advance - tracking_weight * error * dt`` [m] (:func:`path_task_reward`)."""
        return path_task_reward(advance, error, dt, self.tracking_weight)
