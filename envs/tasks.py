"""Tasks: what the end effector must do, how it is rewarded and when it succeeds.

A task is the part of an env that is not the robot: the env
(:class:`~mobman.envs.mobile_manipulator.MobileManipulatorEnv`) and the vector
env are built from one, and all that differs between reaching a set-point and
following a path lives here --

- the task's reset options and the checks of its settings
  (:meth:`ConstrainedTask.request`, :meth:`ConstrainedTask.check_extents`);
- the start of an episode (:meth:`ConstrainedTask.start`, the draws after the
  robot is placed) and the task's state through it (an *episode*:
  :class:`ReachEpisode`, :class:`PathEpisode`), with the step's advance, the
  goal, the observation's tail, the info's keys and the initial condition;
- the same state for ``N`` rows of a vector env (:meth:`ConstrainedTask.batch`:
  :class:`ReachBatch`, :class:`PathBatch`);
- the step's reward, success and termination (:func:`step_outcome`, one
  kernel for the single and the vector env, set by :meth:`ConstrainedTask.step_rule`).

A task never imports a simulator or an env; the env hands it the quantities
it needs (end-effector position, first-joint position, the robot's reach).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from mobman.envs.observation import EXTENT_BOUND, MAX_PATH_SPEED, WORKSPACE_BOUND, write_path_entries
from mobman.envs.paths import PlacedPath, place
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


def goal_distance(ex: float, ey: float, gx: float, gy: float) -> float:
    """``||p_e - goal||`` [m] (a kernel).

    Written out rather than ``math.hypot``, whose CPython and compiled forms
    round differently in the last bit: this gives the single and the vector
    env the same number.
    """
    dx, dy = ex - gx, ey - gy
    return math.sqrt(dx * dx + dy * dy)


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
    success_bonus: float = 0.0  # added to the task term on a success step


def is_success(distance: float, tolerance: float, path: bool, arc: float, length: float) -> bool:
    """Within ``tolerance`` of the goal, and, following a path, at its end (a kernel)."""
    return distance < tolerance and (not path or arc >= length)


def step_outcome(rule, distance, previous_distance, jpinv, margin, advance, arc, length, dt):
    """One step's reward terms and flags from the new state (a kernel: the single and the vector env use it).

    The task term has ``rule.success_bonus`` added on a step that succeeds
    (none added when it is 0, so the default reward is the plain term, bit for bit).

    Returns
    -------
    (reward_task, reward_singularity, reward_constraint, reward, singular, close, success, terminated)
        ``singular`` is ``||J^dagger|| > rho``, ``close`` is ``d(q, F^c) < epsilon``.
    """
    if rule.path:
        reward_task = path_task_reward(advance, distance, dt, rule.tracking_weight)
    else:
        reward_task = reach_task_reward(rule.reward_code, distance, previous_distance, rule.tolerance)
    success = is_success(distance, rule.tolerance, rule.path, arc, length)
    if success and rule.success_bonus != 0.0:
        reward_task += rule.success_bonus
    singular = jpinv > rule.rho
    close = margin < rule.epsilon
    reward_singularity = -rule.singularity_penalty if singular else 0.0
    reward_constraint = -rule.constraint_penalty if close else 0.0
    reward = reward_task + reward_singularity + reward_constraint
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


def option_vector(options: Mapping, key: str, size: int) -> np.ndarray | None:
    """Reset option ``key`` as ``size`` finite floats, or ``None`` when absent; ``ValueError`` naming it."""
    if key not in options or options[key] is None:
        return None
    try:
        value = np.asarray(options[key], dtype=float)
    except OverflowError:  # an integer beyond the float range
        raise ValueError(f"reset option {key!r} must be finite, got {format_value(options[key])}") from None
    except (TypeError, ValueError):
        raise ValueError(f"reset option {key!r} must be {size} numbers, got {format_value(options[key])}") from None
    if value.shape != (size,):
        raise ValueError(f"reset option {key!r} must have shape ({size},), got {value.shape}")
    if not np.all(np.isfinite(value)):
        raise ValueError(f"reset option {key!r} must be finite, got {value.tolist()}")
    return value


def check_in_workspace(key: str, point: np.ndarray, margin: float = 0.0) -> None:
    """``ValueError`` unless ``point`` lies ``margin`` inside the workspace ``|x|, |y| <= WORKSPACE_BOUND``."""
    if np.max(np.abs(point)) + margin > WORKSPACE_BOUND:
        inside = f" at least {margin:.6g} m (the path's radius)" if margin else ""
        raise ValueError(
            f"reset option {key!r} must lie{inside} inside the workspace |x|, |y| <= {WORKSPACE_BOUND:g} m, "
            f"got {point.tolist()}"
        )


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
    success_bonus:
        Added to the task's reward on every step that succeeds (>= 0; 0, the
        default, adds nothing).  With termination at success it is paid once,
        on the last step: it makes finishing worth more than hovering just
        outside ``success_tolerance``.
    """

    name = "task"
    #: Action channels the task adds after the robot's inputs.
    action_channels = 0
    #: Reset options the task takes, besides the robot's ``base_pose`` and ``q``.
    reset_keys: tuple[str, ...] = ()
    #: What :func:`step_outcome` reads of a task that has no such setting.
    reward_code = 0
    tracking_weight = 0.0

    def __init__(
        self,
        success_tolerance: float = 0.05,
        singularity_penalty: float = 0.0,
        constraint_penalty: float = 0.0,
        rho: float = 5.0,
        epsilon: float = 0.1,
        success_bonus: float = 0.0,
    ) -> None:
        self.success_tolerance = check_number("success_tolerance", success_tolerance, positive=True)
        self.success_bonus = check_number("success_bonus", success_bonus, positive=False)
        self.singularity_penalty = check_number("singularity_penalty", singularity_penalty, positive=False)
        self.constraint_penalty = check_number("constraint_penalty", constraint_penalty, positive=False)
        self.rho = check_number("rho", rho, positive=True)
        self.epsilon = check_number("epsilon", epsilon, positive=False)

    @property
    def path_following(self) -> bool:
        """Whether the goal moves along a path (the observation then has the path fields)."""
        return self.action_channels > 0

    def step_rule(self, terminate_on_success: bool, terminate_on_violation: bool) -> StepRule:
        """The numbers :func:`step_outcome` reads for this task in an env with these termination flags."""
        return StepRule(
            path=self.path_following,
            reward_code=self.reward_code,
            tolerance=self.success_tolerance,
            tracking_weight=self.tracking_weight,
            rho=self.rho,
            epsilon=self.epsilon,
            singularity_penalty=self.singularity_penalty,
            constraint_penalty=self.constraint_penalty,
            terminate_on_success=terminate_on_success,
            terminate_on_violation=terminate_on_violation,
            success_bonus=self.success_bonus,
        )

    def check_extents(self) -> None:
        """``ValueError`` for settings whose starts or motion could leave what the observation space holds."""
        raise NotImplementedError

    def request(self, options: Mapping) -> dict:
        """The task's part of a checked reset request (``None`` where the start is drawn); changes nothing."""
        raise NotImplementedError

    def start(self, rng: np.random.Generator, request: Mapping, ee, joint, reach: float):
        """Draw what ``request`` leaves open, after the robot is placed, and return the new episode's state."""
        raise NotImplementedError

    def batch(self, num_envs: int):
        """The task's state for ``num_envs`` rows of a vector env."""
        raise NotImplementedError

    def step_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, singular: bool, close: bool) -> float:
        """The reward of one step of a goal-conditioned env from its goals; only a reach task has one."""
        raise NotImplementedError(f"{type(self).__name__} has no goal-conditioned reward")

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray | float:
        """Vectorised reward for HER relabelling; only a reach task has one."""
        raise NotImplementedError(f"{type(self).__name__} has no goal-conditioned reward")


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
    success_bonus:
        Added to the reward of a step that ends within ``success_tolerance``
        (>= 0, default 0: the reward of ``reward_type`` alone), with every
        ``reward_type``; :meth:`compute_reward` adds it to relabelled
        successes too.
    """

    name = "reach"
    reset_keys = ("goal",)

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
        success_bonus: float = 0.0,
    ) -> None:
        if reward_type not in REWARD_TYPES:
            raise ValueError(f"reward_type must be one of {REWARD_TYPES}, got {reward_type!r}")
        super().__init__(success_tolerance, singularity_penalty, constraint_penalty, rho, epsilon, success_bonus)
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
            f"({reach + (clearance or 0.0):.3g} m) from the first joint"
        )

    def check_extents(self) -> None:
        if self.goal_distance[1] > EXTENT_BOUND:
            raise ValueError(f"goal_distance must have r_max <= {EXTENT_BOUND:g} m, got {list(self.goal_distance)}")

    def request(self, options: Mapping) -> dict:
        goal = option_vector(options, "goal", 2)
        if goal is not None:
            check_in_workspace("goal", goal)
        return {"goal": goal}

    def start(self, rng: np.random.Generator, request: Mapping, ee, joint, reach: float) -> ReachEpisode:
        goal = request.get("goal")
        if goal is None:
            goal = self.sample_goal(rng, ee, joint, reach)
        return ReachEpisode(float(goal[0]), float(goal[1]))

    def batch(self, num_envs: int) -> ReachBatch:
        return ReachBatch(num_envs)

    def distance(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        """``||achieved - desired||`` along the last axis [m]."""
        delta = np.asarray(achieved_goal, dtype=float) - np.asarray(desired_goal, dtype=float)
        return np.sqrt(np.sum(delta * delta, axis=-1))

    def step_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, singular: bool, close: bool) -> float:
        """:meth:`compute_reward` of one pair of goals, shape ``(2,)``, on Python floats (the same number, bit for bit).

        ``singular`` and ``close`` are the step's ``||J^dagger|| > rho`` and
        ``d(q, F^c) < epsilon``; the single goal-conditioned env rewards each
        step with this (a third of its step went to the vectorised call).
        """
        ax, ay = achieved_goal.tolist()
        gx, gy = desired_goal.tolist()
        dx, dy = ax - gx, ay - gy
        distance = math.sqrt(dx * dx + dy * dy)  # np.sum of two squares adds them in this order
        if self.reward_type == "dense":
            reward = -distance
        elif self.reward_type == "sparse":
            reward = -1.0 if distance >= self.success_tolerance else -0.0
        else:
            raise ValueError("reward_type='progress' depends on the previous step and cannot be relabelled")
        if self.success_bonus != 0.0 and distance < self.success_tolerance:
            reward += self.success_bonus
        return reward - self.singularity_penalty * float(singular) - self.constraint_penalty * float(close)

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray | float:
        """Vectorised reward for HER relabelling (``dense`` and ``sparse`` only), ``success_bonus`` included.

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
        if self.success_bonus != 0.0:
            reward = reward + self.success_bonus * (distance < self.success_tolerance)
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
    singularity_penalty, constraint_penalty, rho, epsilon, success_bonus:
        As for :class:`ReachTask` (the bonus is paid on a step that completes the path).

    Reward per step: ``Delta s - tracking_weight * ||p_e - r(s)|| * dt``
    (metres of path covered, minus the tracking error integrated over the
    step), minus the penalties.
    """

    name = "path"
    action_channels = 1  # the path rate a
    reset_keys = ("path_origin", "path_angle")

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
        success_bonus: float = 0.0,
    ) -> None:
        from mobman.envs.paths import make_path

        super().__init__(success_tolerance, singularity_penalty, constraint_penalty, rho, epsilon, success_bonus)
        self.path = make_path(path)
        self.path_speed = check_number("path_speed", path_speed, positive=True)
        self.start_offset = check_number("start_offset", start_offset, positive=False)
        self.tracking_weight = check_number("tracking_weight", tracking_weight, positive=False)
        #: How far the path strays from its start [m].
        self.radius = float(np.max(np.hypot(self.path.points[:, 0], self.path.points[:, 1])))

    def check_extents(self) -> None:
        if self.path_speed > MAX_PATH_SPEED:
            raise ValueError(f"path_speed must be <= {MAX_PATH_SPEED:g} m/s, got {format_value(self.path_speed)}")
        if self.start_offset > EXTENT_BOUND:
            raise ValueError(f"start_offset must be <= {EXTENT_BOUND:g} m, got {format_value(self.start_offset)}")
        if self.radius > EXTENT_BOUND:
            raise ValueError(
                f"path must stay within {EXTENT_BOUND:g} m of its start, got a path reaching {self.radius:.6g} m"
            )

    def request(self, options: Mapping) -> dict:
        origin = option_vector(options, "path_origin", 2)
        if origin is not None:
            check_in_workspace("path_origin", origin, margin=self.radius)
        angle = options.get("path_angle")
        return {
            "path_origin": origin,
            "path_angle": None if angle is None else check_finite("reset option 'path_angle'", angle),
        }

    def start(self, rng: np.random.Generator, request: Mapping, ee, joint, reach: float) -> PathEpisode:
        origin, angle = request.get("path_origin"), request.get("path_angle")
        if origin is None or angle is None:
            sampled_origin, sampled_angle = self.sample_placement(rng, ee)
            origin = sampled_origin if origin is None else origin
            angle = sampled_angle if angle is None else angle
        return PathEpisode(self, PlacedPath(self.path, (float(origin[0]), float(origin[1])), float(angle)))

    def batch(self, num_envs: int) -> PathBatch:
        return PathBatch(self, num_envs)

    def sample_placement(self, rng: np.random.Generator, ee_pos) -> tuple[np.ndarray, float]:
        """Origin (shape ``(2,)`` [m]) and angle [rad] of the path for a new episode."""
        radius = self.start_offset * math.sqrt(rng.uniform())
        bearing = rng.uniform(-math.pi, math.pi)
        origin = np.asarray(ee_pos, dtype=float) + radius * np.array((math.cos(bearing), math.sin(bearing)))
        return origin, float(rng.uniform(-math.pi, math.pi))


class ReachEpisode:
    """A reach episode's task state: a fixed set-point ``goal`` [m]."""

    arc = length = 0.0  # no path: what step_outcome reads of one

    def __init__(self, goal_x: float, goal_y: float) -> None:
        self.goal = (goal_x, goal_y)
        self._goal = np.array(self.goal)

    def condition(self) -> dict:
        """The reset options that reproduce this start."""
        return {"goal": list(self.goal)}

    def advance(self, rate: float, dt: float) -> float:
        """Move the goal over one step; the advance along the path [m] (none)."""
        return 0.0

    def write_tail(self, out, n: int) -> None:
        """Write the task's observation fields after the robot's (none)."""

    def info(self, info: dict, distance: float) -> dict:
        """The step's info with the task's entries (``goal`` a fresh array)."""
        info["goal"] = self._goal.copy()
        return info

    def render_state(self) -> dict:
        return {}


class PathEpisode:
    """A path-following episode's task state: the placed ``path``, the arc length ``arc`` and the path rate."""

    def __init__(self, task: PathTask, path: PlacedPath) -> None:
        self.path, self._speed = path, task.path_speed
        self.length = path.length
        self.arc = self.rate = 0.0
        self.goal = path.point(0.0)

    def condition(self) -> dict:
        return {"path_origin": list(self.path.origin), "path_angle": self.path.angle}

    def advance(self, rate: float, dt: float) -> float:
        """``s' = max(0, a) * path_speed``: ``a <= 0`` holds the reference (Remark 3); the advance [m]."""
        self.rate = rate if rate > 0.0 else 0.0
        previous = self.arc
        self.arc = min(self.length, self.arc + self.rate * self._speed * dt)
        self.goal = self.path.point(self.arc)
        return self.arc - previous

    def write_tail(self, out, n: int) -> None:
        tx, ty = self.path.tangent(self.arc)
        write_path_entries(out, n, tx, ty, self._speed, self.arc / self.length)

    def info(self, info: dict, distance: float) -> dict:
        info["goal"] = np.array(self.goal)
        info["tracking_error"] = distance
        info["path_progress"] = self.arc / self.length
        info["path_rate"] = self.rate
        return info

    def render_state(self) -> dict:
        return {"path": self.path.points}


class ReachBatch:
    """The reach task's state of ``num_envs`` rows: the set-points ``goal`` ``(N, 2)`` [m]."""

    length = 0.0

    def __init__(self, num_envs: int) -> None:
        self.goal = np.zeros((num_envs, 2))
        self.arc = np.zeros(num_envs)  # no path: what the outcome kernel reads of one
        self._advance = np.zeros(num_envs)

    def commit(self, rows: Sequence[int], episodes: Sequence[ReachEpisode]) -> None:
        """Start the rows' episodes."""
        self.goal[rows] = [episode.goal for episode in episodes]

    def advance(self, stepped: np.ndarray, rate: np.ndarray | None, dt: float) -> np.ndarray:
        """Move the stepped rows' goals over one step; each row's advance along its path [m] (none)."""
        return self._advance

    def write_tail(self, flat: np.ndarray, index, n: int) -> None:
        """Write the rows' task fields of the observation (none) into ``flat``, the rows ``index`` of ``n`` joints."""

    def info(self, values: dict, index, distance: np.ndarray, started: bool) -> None:
        """Add the rows' task entries to ``values`` (an info's arrays at ``index``; ``started``: at reset)."""

    def episode(self, row: int) -> ReachEpisode:
        """Row ``row``'s state as a single env's episode."""
        return ReachEpisode(*self.goal[row].tolist())


class PathBatch:
    """The path task's state of ``num_envs`` rows: placement, arc length, path rate and reference point."""

    def __init__(self, task: PathTask, num_envs: int) -> None:
        from mobman.envs import batched  # numba: the vector env's only

        self._task, self._path_entries_rows = task, batched.path_entries_rows
        self.length = task.path.length
        self.goal = np.zeros((num_envs, 2))
        self.arc = np.zeros(num_envs)
        self.rate = np.zeros(num_envs)
        self.origin = np.zeros((num_envs, 2))
        self.cos, self.sin = np.ones(num_envs), np.zeros(num_envs)

    def commit(self, rows: Sequence[int], episodes: Sequence[PathEpisode]) -> None:
        self.goal[rows] = [episode.goal for episode in episodes]
        self.origin[rows] = [episode.path.origin for episode in episodes]
        self.cos[rows] = [episode.path.cos for episode in episodes]
        self.sin[rows] = [episode.path.sin for episode in episodes]
        self.arc[rows] = 0.0
        self.rate[rows] = 0.0

    def advance(self, stepped: np.ndarray, rate: np.ndarray, dt: float) -> np.ndarray:
        """:meth:`PathEpisode.advance` of every stepped row."""
        previous = self.arc.copy()
        self.rate[stepped] = np.maximum(rate[stepped], 0.0)
        self.arc[stepped] = np.minimum(self.length, self.arc[stepped] + self.rate[stepped] * self._task.path_speed * dt)
        px, py = self._task.path.point_batch(self.arc[stepped])
        gx, gy = place(px, py, self.origin[stepped, 0], self.origin[stepped, 1], self.cos[stepped], self.sin[stepped])
        self.goal[stepped, 0], self.goal[stepped, 1] = gx, gy
        return self.arc - previous

    def write_tail(self, flat: np.ndarray, index, n: int) -> None:
        arc = self.arc[index]
        tx, ty = self._task.path.tangent_batch(arc)
        tx, ty = place(tx, ty, 0.0, 0.0, self.cos[index], self.sin[index])
        self._path_entries_rows(flat, n, tx, ty, self._task.path_speed, arc / self.length)

    def info(self, values: dict, index, distance: np.ndarray, started: bool) -> None:
        values["tracking_error"] = distance
        values["path_progress"] = np.zeros(len(distance)) if started else self.arc[index] / self.length
        values["path_rate"] = np.zeros(len(distance)) if started else self.rate[index].copy()

    def episode(self, row: int) -> PathEpisode:
        angle = math.atan2(self.sin[row], self.cos[row])
        episode = PathEpisode(self._task, PlacedPath(self._task.path, self.origin[row], angle))
        episode.arc, episode.rate = float(self.arc[row]), float(self.rate[row])
        episode.goal = tuple(self.goal[row].tolist())
        return episode
