"""The Gymnasium env that joins a robot, a simulator backend and a task."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mobman.envs import observation as layout
from mobman.envs.kinematic_simulator import KinematicSimulator
from mobman.envs.presets import get_robot
from mobman.envs.robot import RobotDescription, check_finite, check_flag, check_number
from mobman.envs.tasks import PathTask, ReachTask

TASKS = ("reach", "path")

BACKENDS = ("kinematic", "pymunk")


def make_simulator(
    backend: str, robot: RobotDescription, stop_margin: float = 0.1, options: Mapping[str, Any] | None = None
):
    """Build a simulator backend by name (``"kinematic"`` or ``"pymunk"``)."""
    options = dict(options or {})
    if backend == "kinematic":
        if options:
            raise ValueError(f"the kinematic backend takes no backend_options, got {sorted(options)}")
        return KinematicSimulator(robot, stop_margin=stop_margin)
    if backend == "pymunk":
        from mobman.envs.pymunk_simulator import PymunkSimulator

        return PymunkSimulator(robot, stop_margin=stop_margin, **options)
    raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")


class MobileManipulatorEnv(gym.Env):
    r"""A planar mobile manipulator: a unicycle platform carrying a revolute/prismatic arm.

    ## Description
    The platform is a differential-drive (unicycle) base whose reference point
    ``p_m`` is the midpoint of the drive-wheel axle; the arm's first joint is
    revolute and sits on the axle line, ``p_jm = d R e2``.  The arm must bring
    its operational point ``p_e`` to a set-point ``p*`` without driving into a
    singular configuration (large ``||J^dagger||``) or out of its feasible joint
    set ``F`` -- the problem of Markdahl & Hu's hybrid controller.  The
    dynamics are System 1 of the paper (equations 5-7), simulated exactly by
    the ``"kinematic"`` backend or physically by the ``"pymunk"`` backend.

    ## Action Space
    ``Box(-1, 1, (2 + n,), float32)``: ``[u_v, u_omega, u_q1 .. u_qn]``
    (path following appends the path rate ``a``: ``s' = max(0, a) * path_speed``)
    normalised by the input bounds of equation (8) (``robot.input_bounds``:
    [m/s], [rad/s], [rad/s] or [m/s]).  Values outside ``[-1, 1]`` are
    clipped; NaN, infinite or wrongly shaped actions raise ``ValueError`` and
    leave the state unchanged.

    ## Observation Space
    ``Box(low, high, (14 + n,), float32)`` with finite bounds
    (:func:`mobman.envs.observation.bounds`), laid out as in
    :mod:`mobman.envs.observation`: platform position [m], heading as
    ``(cos, sin)``, ``q`` [rad or m], end effector [m], set-point [m], the
    error ``p* - p_e`` in the inertial and platform frames [m],
    ``||J^dagger||`` (clipped to 100) [1/m] and ``d(q, F^c)``.  With
    ``goal_conditioned=True`` a ``Dict`` with ``observation`` (length
    ``8 + n``), ``achieved_goal = p_e`` and ``desired_goal = p*`` (for HER;
    :class:`GoalConditionedMobileManipulatorEnv`, which adds ``compute_reward``).

    ## Rewards
    $$ r_t = r^{task}_t - w_\rho \, 1[\|J^\dagger\| > \rho] - w_\varepsilon \, 1[d(q, F^c) < \varepsilon] $$
    with $r^{task} = -\|p_e - p^*\|$ (``dense``), the decrease of that distance
    over the step (``progress``) or $-1[\|p_e - p^*\| \ge tol]$ (``sparse``).
    Each term is also in ``info`` (``reward_task``, ``reward_singularity``,
    ``reward_constraint``).

    ## Starting State
    Platform position uniform in ``[-1, 1]^2`` m, heading uniform in
    ``(-pi, pi]``; ``q`` uniform in ``{q in F : d(q, F^c) >= init_margin}``
    (near-singular configurations included), ``q1`` uniform in ``(-pi, pi]``;
    the set-point uniform by area in an annulus of radii ``goal_distance``
    around the initial end effector and at least ``reach + 0.1`` m from the
    first joint, so the platform must move.  ``reset(options=...)`` accepts
    ``base_pose``, ``q`` and ``goal`` to set any of these exactly.

    Every reset's ``info["initial_condition"]`` holds the options that
    reproduce it exactly (``base_pose``, ``q`` and ``goal``, or
    ``path_origin`` and ``path_angle`` for path following).

    ## Episode End
    Terminated when ``||p_e - p*|| < success_tolerance`` (if
    ``terminate_on_success``) or, with ``terminate_on_violation``, when
    ``d(q, F^c) < 0``; truncated by the spec's ``max_episode_steps`` (600
    steps = 30 s at the default ``dt``: the hybrid controller reaches the
    farthest sampled set-point well within it, see README) and when the
    physics backend reports an error (``info["physics_error"]``).

    ## Arguments
    - ``robot``: a preset name (``"paper_3r"``, ``"rpr"``, ``"dual_arm"``) or a
      :class:`~mobman.envs.robot.RobotDescription`.
    - ``task``: ``"reach"`` (a set-point) or ``"path"`` (follow ``path``: a shape
      name, a :class:`~mobman.envs.paths.Path` or way-points, at ``path_speed``
      [m/s]; starts within ``start_offset`` [m] of the end effector; reward
      ``Delta s - tracking_weight * error * dt``; success: the end of the path
      reached within ``success_tolerance``; see :class:`~mobman.envs.tasks.PathTask`).
    - ``backend``: ``"pymunk"`` (default: rigid bodies, motors with bounded
      forces, hard stops) or ``"kinematic"`` (System 1 integrated exactly);
      ``backend_options``: the backend's keyword arguments
      (:class:`mobman.envs.pymunk_simulator.PymunkOptions`).
    - ``dt``: control period [s], default 0.05 (same for every backend).
    - ``goal_conditioned``: Dict observations for HER.
    - ``reward_type``, ``success_tolerance``, ``goal_distance``: see :class:`~mobman.envs.tasks.ReachTask`;
      ``goal_clearance``: how far beyond the arm's reach (from the first joint) a
      sampled set-point lies [m] (``None`` allows set-points the arm alone can
      reach, for near-target curricula; a ``goal_distance`` annulus that leaves
      no point beyond ``reach + goal_clearance`` raises ``ValueError`` at reset).
    - ``rho``, ``epsilon``: thresholds of ``cost`` and penalties
      (``||J^dagger|| > rho`` or ``d(q, F^c) < epsilon`` costs 1).
    - ``singularity_penalty``, ``constraint_penalty``: penalty weights.
    - ``init_margin``: smallest ``d(q, F^c)`` of a sampled initial ``q``.
    - ``stop_margin``: hard joint stops sit this far outside each box limit.
    - ``terminate_on_success``, ``terminate_on_violation``.
    - ``render_mode``: ``"human"`` or ``"rgb_array"``.

    ## Version History
    - v0: initial release (pymunk backend by default).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(
        self,
        robot: str | RobotDescription = "paper_3r",
        task: str = "reach",
        backend: str = "pymunk",
        backend_options: Mapping[str, Any] | None = None,
        dt: float = 0.05,
        goal_conditioned: bool = False,
        reward_type: str = "dense",
        success_tolerance: float = 0.05,
        goal_distance: tuple[float, float] = (1.0, 4.0),
        goal_clearance: float | None = 0.1,
        rho: float = 5.0,
        epsilon: float = 0.1,
        singularity_penalty: float = 0.0,
        constraint_penalty: float = 0.0,
        init_margin: float = 0.0,
        stop_margin: float = 0.1,
        terminate_on_success: bool = True,
        terminate_on_violation: bool = False,
        path: Any = "figure_eight",
        path_speed: float = 0.25,
        start_offset: float = 0.3,
        tracking_weight: float = 1.0,
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        self.robot = get_robot(robot)
        if task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {task!r}")
        dt = check_number("dt", dt)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        init_margin = check_number("init_margin", init_margin, positive=False)
        if goal_clearance is not None:
            goal_clearance = check_number("goal_clearance", goal_clearance, positive=False)
        goal_conditioned = check_flag("goal_conditioned", goal_conditioned)
        terminate_on_success = check_flag("terminate_on_success", terminate_on_success)
        terminate_on_violation = check_flag("terminate_on_violation", terminate_on_violation)
        if goal_conditioned and not isinstance(self, GoalConditionedMobileManipulatorEnv):
            raise ValueError(
                "goal_conditioned=True needs GoalConditionedMobileManipulatorEnv (ids ending in Goal-v0), "
                "which adds compute_reward for HER"
            )
        if goal_conditioned and reward_type == "progress":
            raise ValueError("reward_type='progress' cannot be used with goal_conditioned=True (HER relabels rewards)")
        if task == "path" and goal_conditioned:
            raise ValueError("task='path' has no goal-conditioned variant, got goal_conditioned=True")
        shared = dict(
            success_tolerance=success_tolerance,
            singularity_penalty=singularity_penalty,
            constraint_penalty=constraint_penalty,
            rho=rho,
            epsilon=epsilon,
        )
        if task == "path":
            self.task = PathTask(
                path=path, path_speed=path_speed, start_offset=start_offset, tracking_weight=tracking_weight, **shared
            )
        else:
            self.task = ReachTask(
                reward_type=reward_type, goal_distance=goal_distance, min_goal_clearance=goal_clearance, **shared
            )
        self.path_following = task == "path"
        self.backend = backend
        self.simulator = make_simulator(backend, self.robot, stop_margin, backend_options)
        self.dt = float(dt)
        self.goal_conditioned = goal_conditioned
        self.init_margin = float(init_margin)
        self.terminate_on_success = terminate_on_success
        self.terminate_on_violation = terminate_on_violation
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / self.dt))}
        self.rho = self.task.rho
        self.epsilon = self.task.epsilon

        n = self.robot.n
        self._n = n
        self._bounds = tuple(float(b) for b in self.robot.input_bounds)
        self._kinematics = self.robot.kinematics
        self._feasible = self.robot.feasible_set
        self._action_size = 2 + n + (1 if self.path_following else 0)
        self.action_space = spaces.Box(-1.0, 1.0, (self._action_size,), dtype=np.float32)
        low, high = layout.bounds(self.robot, stop_margin, self.path_following)
        flat = spaces.Box(low, high, dtype=np.float32)
        if self.goal_conditioned:
            keep = layout.goal_conditioned_indices(n)
            point = spaces.Box(-layout.POSITION_BOUND, layout.POSITION_BOUND, (2,), dtype=np.float32)
            self.observation_space = spaces.Dict(
                {
                    "observation": spaces.Box(low[keep], high[keep], dtype=np.float32),
                    "achieved_goal": point,
                    "desired_goal": point,
                }
            )
        else:
            self.observation_space = flat
        self._goal = (0.0, 0.0)
        self._time = 0.0
        self._distance = 0.0
        self._measure: tuple = ()
        self._renderer = None
        self._path = None  # the placed path of this episode
        self._arc = 0.0  # s [m]
        self._path_rate = 0.0
        self._initial_condition: dict[str, Any] = {}

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        allowed = {"base_pose", "q", "path_origin", "path_angle"} if self.path_following else {"base_pose", "q", "goal"}
        unknown = set(options) - allowed
        if unknown:
            raise ValueError(f"reset options may hold {sorted(allowed)}, got unknown keys {sorted(unknown)}")
        rng = self.np_random
        base_pose = self._option_vector(options, "base_pose", 3)
        q = self._option_vector(options, "q", self._n)
        if base_pose is None:
            base_pose = np.array((rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), rng.uniform(-math.pi, math.pi)))
        if q is None:
            q = self._feasible.sample(rng, self.init_margin)
        self.simulator.reset(base_pose, q)
        self._time = 0.0
        self._measure = self._read_state()
        ee = np.array(self._measure[2])
        if self.path_following:
            origin = self._option_vector(options, "path_origin", 2)
            angle = options.get("path_angle")
            if angle is not None:
                angle = check_finite("reset option 'path_angle'", angle)
            if origin is None or angle is None:
                sampled_origin, sampled_angle = self.task.sample_placement(rng, ee)
                origin = sampled_origin if origin is None else origin
                angle = sampled_angle if angle is None else angle
            self._path = self.task.path.placed(origin, float(angle))
            self._arc = 0.0
            self._path_rate = 0.0
            self._goal = self._path.point(0.0)
            extra = {"path_origin": [float(v) for v in origin], "path_angle": float(angle)}
        else:
            goal = self._option_vector(options, "goal", 2)
            if goal is None:
                x, y, theta = self._measure[0]
                joint = np.array(self._kinematics.joint_position(x, y, theta))
                goal = self.task.sample_goal(rng, ee, joint, self.robot.reach)
            self._goal = (float(goal[0]), float(goal[1]))
            extra = {"goal": list(self._goal)}
        self._initial_condition = {
            "base_pose": [float(v) for v in self._measure[0]],
            "q": [float(v) for v in self._measure[1]],
            **extra,
        }
        self._distance = self._goal_distance()
        info = self._info(0.0, 0.0, 0.0, self._distance)
        info["initial_condition"] = {key: value for key, value in self._initial_condition.items()}
        if self.render_mode == "human":
            self.render()
        return self._observation(), info

    def step(self, action):
        u = self._scaled_action(action)
        rate = u.pop() if self.path_following else 0.0
        self.simulator.step(u, self.dt)
        self._time += self.dt
        error = self.simulator.physics_error
        if error is None:
            self._measure = self._read_state()
        task = self.task
        if self.path_following:
            # s' = max(0, a) * path_speed: a <= 0 holds the reference (Remark 3)
            self._path_rate = rate if rate > 0.0 else 0.0
            previous_arc = self._arc
            self._arc = min(self._path.length, self._arc + self._path_rate * task.path_speed * self.dt)
            self._goal = self._path.point(self._arc)
        previous = self._distance
        distance = self._goal_distance()
        self._distance = distance
        _, _, _, jpinv, margin = self._measure
        if self.path_following:
            reward_task = task.task_reward(self._arc - previous_arc, distance, self.dt)
        else:
            reward_task = task.task_reward(distance, previous)
        reward_singularity = -task.singularity_penalty if jpinv > task.rho else 0.0
        reward_constraint = -task.constraint_penalty if margin < task.epsilon else 0.0
        reward = reward_task + reward_singularity + reward_constraint
        info = self._info(reward_task, reward_singularity, reward_constraint, distance)
        terminated = (self.terminate_on_success and info["is_success"]) or (
            self.terminate_on_violation and margin < 0.0
        )
        truncated = False
        if error is not None:
            info["physics_error"] = error
            truncated = True
        observation = self._observation()
        if self.goal_conditioned:
            # HER recomputes rewards from the float32 goals: use exactly those here too
            reward = self.task.compute_reward(observation["achieved_goal"], observation["desired_goal"], info)
            info["reward_task"] = reward - reward_singularity - reward_constraint
        if self.render_mode == "human":
            self.render()
        return observation, reward, bool(terminated), truncated, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self._renderer is None:
            from mobman.envs.rendering import Renderer

            self._renderer = Renderer(self.robot, mode=self.render_mode, fps=self.metadata["render_fps"])
        return self._renderer.render(self.render_state())

    def render_state(self) -> dict[str, Any]:
        """What a renderer draws: pose, ``q``, end effector, set-point, thresholds."""
        base_pose, q, ee, jpinv, margin = self._measure
        return {
            "base_pose": base_pose,
            "q": q,
            "ee_pos": ee,
            "goal": self._goal,
            "jpinv_norm": jpinv,
            "joint_margin": margin,
            "rho": self.rho,
            "epsilon": self.epsilon,
            "time": self._time,
            **({"path": self._path.points} if self.path_following else {}),
        }

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.simulator.close()

    # ------------------------------------------------------------- helpers
    def _option_vector(self, options, key: str, size: int):
        if key not in options or options[key] is None:
            return None
        try:
            value = np.asarray(options[key], dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"reset option {key!r} must be {size} numbers, got {options[key]!r}") from None
        if value.shape != (size,):
            raise ValueError(f"reset option {key!r} must have shape ({size},), got {value.shape}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"reset option {key!r} must be finite, got {value.tolist()}")
        return value

    def _scaled_action(self, action) -> list[float]:
        size = self._action_size
        try:
            values = action.tolist() if isinstance(action, np.ndarray) else np.asarray(action, dtype=float).tolist()
        except (TypeError, ValueError):
            raise ValueError(f"action must be {size} numbers, got {action!r}") from None
        if not isinstance(values, list) or len(values) != size or isinstance(values[0], list):
            raise ValueError(f"action must have shape ({size},), got {np.shape(action)}")
        u = []
        for value, bound in zip(values, self._bounds + (1.0,) if self.path_following else self._bounds):
            try:
                finite = math.isfinite(value)
            except TypeError:  # text or None in an object array
                raise ValueError(f"action must be {size} numbers, got {action!r}") from None
            if not finite:
                raise ValueError(f"action must be finite, got {values}")
            u.append((1.0 if value > 1.0 else -1.0 if value < -1.0 else value) * bound)
        return u

    def _read_state(self) -> tuple:
        """Measure everything reported from the simulator's state, in model coordinates."""
        x, y, theta = self.simulator.base_pose
        q = self.simulator.q
        fx, fy, jpinv = self._kinematics.measure(q, theta)
        jx, jy = self._kinematics.joint_position(x, y, theta)
        return (x, y, theta), q, (jx + fx, jy + fy), jpinv, self._feasible.margin(q)

    def _goal_distance(self) -> float:
        ee = self._measure[2]
        return math.hypot(ee[0] - self._goal[0], ee[1] - self._goal[1])

    def _observation(self):
        (x, y, theta), q, (ex, ey), jpinv, margin = self._measure
        gx, gy = self._goal
        c, s = math.cos(theta), math.sin(theta)
        jpinv = jpinv if jpinv < layout.JPINV_NORM_CLIP else layout.JPINV_NORM_CLIP
        head = [x, y, c, s, *q, ex, ey]
        tail = [jpinv, margin]
        if self.path_following:
            tx, ty = self._path.tangent(self._arc)
            speed = self.task.path_speed
            tail = tail + [tx * speed, ty * speed, self._arc / self._path.length]
        if not self.goal_conditioned:
            dx, dy = gx - ex, gy - ey
            return np.array(head + [gx, gy, dx, dy, c * dx + s * dy, -s * dx + c * dy] + tail, dtype=np.float32)
        return {
            "observation": np.array(head + tail, dtype=np.float32),
            "achieved_goal": np.array((ex, ey), dtype=np.float32),
            "desired_goal": np.array((gx, gy), dtype=np.float32),
        }

    def _info(self, reward_task: float, reward_singularity: float, reward_constraint: float, distance: float) -> dict:
        base_pose, q, ee, jpinv, margin = self._measure
        cost = 1.0 if (margin < self.epsilon or jpinv > self.rho) else 0.0
        success = distance < self.task.success_tolerance
        if self.path_following:
            success = success and self._arc >= self._path.length
        info = {
            "q": np.array(q),
            "base_pose": np.array(base_pose),
            "ee_pos": np.array(ee),
            "goal": np.array(self._goal),
            "distance": distance,
            "jpinv_norm": jpinv,
            "joint_margin": margin,
            "is_success": success,
            "cost": cost,
            "time": self._time,
            "reward_task": reward_task,
            "reward_singularity": reward_singularity,
            "reward_constraint": reward_constraint,
        }
        if self.path_following:
            info["tracking_error"] = distance
            info["path_progress"] = self._arc / self._path.length
            info["path_rate"] = self._path_rate
        return info


class GoalConditionedMobileManipulatorEnv(MobileManipulatorEnv):
    """The goal-conditioned variant (``Dict`` observations, vectorised ``compute_reward``) for HER.

    Same arguments as :class:`MobileManipulatorEnv`, with ``goal_conditioned``
    fixed to ``True``; ``reward_type`` is ``"dense"`` or ``"sparse"``.
    """

    def __init__(self, **kwargs) -> None:
        if not kwargs.pop("goal_conditioned", True):
            raise ValueError(
                "GoalConditionedMobileManipulatorEnv is always goal-conditioned, got goal_conditioned=False"
            )
        super().__init__(goal_conditioned=True, **kwargs)

    def compute_reward(self, achieved_goal, desired_goal, info):
        """Vectorised reward for HER relabelling; see :meth:`mobman.envs.tasks.ReachTask.compute_reward`."""
        return self.task.compute_reward(achieved_goal, desired_goal, info)
