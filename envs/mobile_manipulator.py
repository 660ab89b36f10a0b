"""The Gymnasium env that joins a robot, a simulator backend and a task."""

from __future__ import annotations

import math
import operator
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from mobman.envs import observation as layout
from mobman.envs.feasible_set import box_margin
from mobman.envs.kinematic_simulator import KinematicSimulator
from mobman.envs.kinematics import joint_position, measure
from mobman.envs.observation import EXTENT_BOUND, WORKSPACE_BOUND, observation_layout
from mobman.envs.presets import get_robot
from mobman.envs.rendering import DEFAULT_SIZE, Renderer, check_size
from mobman.envs.robot import RobotDescription, check_flag, check_number, clip_scale, format_value
from mobman.envs.tasks import (
    ConstrainedTask,
    PathTask,
    ReachTask,
    check_in_workspace,
    goal_distance,
    is_success,
    option_vector,
    step_outcome,
)

TASKS = ("reach", "path")

BACKENDS = ("kinematic", "pymunk")

_WORKSPACE_LOW = -WORKSPACE_BOUND

#: Shortest accepted control period [s].
MIN_DT = 1.0e-4
#: Longest accepted control period [s]: at 1 s the pymunk solver's sub-steps (dt / 4) no longer hold the
#: rpr preset's prismatic servo (blow-ups in one step in eight under random actions); at 0.5 s none in 300.
MAX_DT = 0.5


def make_simulator(
    backend: str, robot: RobotDescription, stop_margin: float = 0.1, options: Mapping[str, Any] | None = None
):
    """Build a simulator backend by name (``"kinematic"`` or ``"pymunk"``)."""
    if options is not None and not isinstance(options, Mapping):
        raise ValueError(f"backend_options must be a dict of keyword arguments, got {format_value(options)}")
    options = dict(options or {})
    if backend == "kinematic":
        if options:
            raise ValueError(f"the kinematic backend takes no backend_options, got {sorted(map(str, options))}")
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
    ``||J^dagger||`` (clipped to 100) [1/m] and ``d(q, F^c)`` (clipped to
    ``+-1e4``: an arm without limits has ``d = inf``);
    ``env.unwrapped.observation_layout`` maps each field's name to its slice
    (:class:`~mobman.envs.observation.ObservationLayout`).  With
    ``goal_conditioned=True`` a ``Dict`` with ``observation`` (length
    ``8 + n``), ``achieved_goal = p_e`` and ``desired_goal = p*`` (for HER;
    :class:`GoalConditionedMobileManipulatorEnv`, which adds ``compute_reward``).
    With ``goal_features=True`` five entries follow the others: the unit
    vector toward the set-point in both frames and
    ``ln(||p* - p_e|| + 1 mm)`` (``observation.GOAL_FEATURE_FIELDS``).

    Every observation lies in ``observation_space``: positions stay in the
    square workspace ``|x|, |y| <= 1000`` m (``observation.WORKSPACE_BOUND``)
    and the arm within 100 m of ``p_m`` (``observation.EXTENT_BOUND``), so no
    entry comes near the declared ``+-1e4``; arguments and reset options that
    would leave it are refused with ``ValueError`` (see Arguments and
    Starting State).

    ## Rewards
    $$ r_t = r^{task}_t - w_\rho \, 1[\|J^\dagger\| > \rho] - w_\varepsilon \, 1[d(q, F^c) < \varepsilon] $$
    with $r^{task} = -\|p_e - p^*\|$ (``dense``), the decrease of that distance
    over the step (``progress``) or $-1[\|p_e - p^*\| \ge tol]$ (``sparse``),
    plus ``success_bonus`` $b \ge 0$ on a step that succeeds:
    $r^{task}_t \mathrel{+}= b \, 1[\|p_e - p^*\| < tol]$ (path following: on
    the step that completes the path).  The default $b = 0$ is the reward
    without a bonus, bit for bit.  With ``terminate_on_success`` (the default)
    the episode's return after success is 0, so with ``dense`` alone the
    last centimetres before the tolerance are worth little more than the
    distance itself per step of delay, and a policy may settle just outside
    it; a bonus makes finishing worth ``b`` more.  Each term is also in
    ``info`` (``reward_task``, the bonus included, ``reward_singularity``,
    ``reward_constraint``); the goal-conditioned env's ``compute_reward``
    pays the bonus to relabelled successes as well.

    ## Costs
    Safety-Gymnasium's convention, one indicator per constraint and their union:
    $$ c^{sing}_t = 1[\|J^\dagger\| > \rho], \quad c^{joint}_t = 1[d(q, F^c) < \varepsilon], \quad
       c_t = \max(c^{sing}_t, c^{joint}_t) $$
    in ``info["cost_singularity"]``, ``info["cost_joint_limit"]`` and
    ``info["cost"]`` (so ``cost`` is 1 when either constraint is violated, not
    their sum; ``cost <= cost_singularity + cost_joint_limit``), on every step
    and after reset, in every variant (reach, path, goal-conditioned).

    ## Starting State
    Platform position uniform in ``[-1, 1]^2`` m, heading uniform in
    ``(-pi, pi]``; ``q`` uniform in ``{q in F : d(q, F^c) >= init_margin}``
    (near-singular configurations included), ``q1`` uniform in ``(-pi, pi]``;
    the set-point uniform by area in an annulus of radii ``goal_distance``
    around the initial end effector and at least ``reach + 0.1`` m from the
    first joint, so the platform must move.  ``reset(options=...)`` accepts
    ``base_pose``, ``q`` and ``goal`` (``path_origin``, ``path_angle`` for path
    following) to set any of these exactly: ``base_pose`` and ``goal`` within
    the workspace ``|x|, |y| <= 1000`` m, the placed path too (``path_origin``
    at least the path's radius inside it); a ``q`` beyond a hard stop starts on
    the stop.  Options are checked before anything changes: a refused reset
    (``ValueError``) leaves the env, its random generator included, exactly as
    it was.

    Every reset's ``info["initial_condition"]`` holds the options that
    reproduce it exactly (``base_pose``, ``q`` and ``goal``, or
    ``path_origin`` and ``path_angle`` for path following).

    ## Episode End
    Terminated when ``||p_e - p*|| < success_tolerance`` (if
    ``terminate_on_success``) or, with ``terminate_on_violation``, when
    ``d(q, F^c) < 0``; truncated by the spec's ``max_episode_steps`` (600
    steps = 30 s at the default ``dt``: the hybrid controller reaches the
    farthest sampled set-point well within it, see README) and, with
    ``info["physics_error"]`` saying why, when the physics backend reports an
    error or the platform leaves the workspace (the observation then holds the
    last state inside it).  Calling ``step`` after the env terminated or
    truncated the episode, or before the first ``reset``, raises
    ``gymnasium.error.ResetNeeded``.

    ## Arguments
    - ``robot``: a preset name (``"paper_3r"``, ``"rpr"``, ``"dual_arm"``), a
      :class:`~mobman.envs.robot.RobotDescription`, its dict form
      (:meth:`~mobman.envs.robot.RobotDescription.to_dict`, what
      ``env.spec.to_json()`` writes, so ``gym.make(EnvSpec.from_json(...))``
      rebuilds a custom robot), or the path of a ``.yml`` / ``.yaml`` /
      ``.json`` file holding that dict (read as data only, see
      :mod:`mobman.envs.robot_file`; on the command line ``--env-kwargs
      robot=my_robot.yml``)::

          # my_robot.yml
          joints:
            - {kind: revolute, length: 0.5}
            - {kind: revolute, length: 0.5, lower: -2.0944, upper: 2.0944}
            - {kind: prismatic, length: 0.3, lower: 0.0, upper: 0.4, max_velocity: 0.5}
          q_star: [0.8, 1.5, 0.2]
          platform: {max_speed: 0.8}

      A missing file, bad syntax or a bad field raises ``ValueError`` naming
      the file (and the field).  The arm must stay within 100 m of ``p_m``
      (reach, ``|axle_offset|`` and the prismatic stops' overshoot).
    - ``task``: the part the env is built from besides the robot (``env.task``:
      :class:`~mobman.envs.tasks.ReachTask` or :class:`~mobman.envs.tasks.PathTask`,
      which own the task's reset options, goal, reward, success and
      observation fields): ``"reach"`` (a set-point) or ``"path"`` (follow ``path``: a shape
      name, a :class:`~mobman.envs.paths.Path` or way-points, at ``path_speed``
      [m/s], at most 100; starts within ``start_offset`` [m] (at most 100) of
      the end effector; the path at most 100 m from its start; reward
      ``Delta s - tracking_weight * error * dt``; success: the end of the path
      reached within ``success_tolerance``; see :class:`~mobman.envs.tasks.PathTask`).
    - ``backend``: ``"pymunk"`` (default: rigid bodies, motors with bounded
      forces, hard stops) or ``"kinematic"`` (System 1 integrated exactly);
      ``backend_options``: the backend's keyword arguments
      (:class:`mobman.envs.pymunk_simulator.PymunkOptions`).
    - ``dt``: control period [s], in ``[1e-4, 0.5]`` (``MIN_DT``, ``MAX_DT``),
      default 0.05 (same for every backend).
    - ``goal_conditioned``: Dict observations for HER.
    - ``goal_features``: append the set-point's direction and log-distance to
      the flat observation (off by default; not with ``goal_conditioned``).
      The error entries shrink with the distance, so a learned policy sees
      the way to the goal fade as it nears it; these keep it at full scale.
    - ``reward_type``, ``success_tolerance``, ``success_bonus``, ``goal_distance``: see
      :class:`~mobman.envs.tasks.ReachTask` (``goal_distance``'s ``r_max`` at
      most 100 m); ``goal_clearance``: how far beyond the arm's reach (from the first joint) a
      sampled set-point lies [m] (``None`` allows set-points the arm alone can
      reach, for near-target curricula; a ``goal_distance`` annulus that leaves
      no point beyond ``reach + goal_clearance`` raises ``ValueError`` at reset).
    - ``rho``, ``epsilon``: thresholds of the costs and penalties
      (``||J^dagger|| > rho`` or ``d(q, F^c) < epsilon`` costs 1).
    - ``singularity_penalty``, ``constraint_penalty``: penalty weights.
    - ``init_margin``: smallest ``d(q, F^c)`` of a sampled initial ``q``.
    - ``stop_margin``: hard joint stops sit this far outside each box limit.
    - ``terminate_on_success``, ``terminate_on_violation``.
    - ``render_mode``: ``"human"`` or ``"rgb_array"``; ``width``, ``height``:
      image size [px] of both, integers in ``[64, 4096]``, default 400 (as
      Gymnasium's MuJoCo envs take them).

    Numbers are Python or numpy numbers; ``bool``, text, NaN, infinities and
    integers beyond the float range (``10**400``) raise ``ValueError`` naming
    the argument and the value.

    ## Version History
    - v0: initial release (pymunk backend by default).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(
        self,
        robot: str | RobotDescription | Mapping[str, Any] = "paper_3r",
        task: str = "reach",
        backend: str = "pymunk",
        backend_options: Mapping[str, Any] | None = None,
        dt: float = 0.05,
        goal_conditioned: bool = False,
        goal_features: bool = False,
        reward_type: str = "dense",
        success_tolerance: float = 0.05,
        success_bonus: float = 0.0,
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
        width: int = DEFAULT_SIZE,
        height: int = DEFAULT_SIZE,
    ) -> None:
        super().__init__()
        self.robot = get_robot(robot)
        if task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {task!r}")
        dt = check_number("dt", dt)
        if not MIN_DT <= dt <= MAX_DT:
            raise ValueError(f"dt must lie in [{MIN_DT:g}, {MAX_DT:g}] s, got {format_value(dt)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.width, self.height = check_size("width", width), check_size("height", height)
        init_margin = check_number("init_margin", init_margin, positive=False)
        stop_margin = check_number("stop_margin", stop_margin, positive=False)
        if goal_clearance is not None:
            goal_clearance = check_number("goal_clearance", goal_clearance, positive=False)
        goal_conditioned = check_flag("goal_conditioned", goal_conditioned)
        goal_features = check_flag("goal_features", goal_features)
        observation_layout(self.robot.n, False, goal_conditioned, goal_features)  # refuses the two together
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
            success_bonus=success_bonus,
            singularity_penalty=singularity_penalty,
            constraint_penalty=constraint_penalty,
            rho=rho,
            epsilon=epsilon,
        )
        #: The task part: its reset, goal, reward, success and observation fields (:mod:`mobman.envs.tasks`).
        self.task: ConstrainedTask
        if task == "path":
            self.task = PathTask(
                path=path, path_speed=path_speed, start_offset=start_offset, tracking_weight=tracking_weight, **shared
            )
        else:
            self.task = ReachTask(
                reward_type=reward_type, goal_distance=goal_distance, min_goal_clearance=goal_clearance, **shared
            )
        self.path_following = self.task.path_following
        self._check_extents(stop_margin)
        self.task.check_extents()
        self.backend = backend
        self.simulator = make_simulator(backend, self.robot, stop_margin, backend_options)
        self.dt = float(dt)
        self.goal_conditioned = goal_conditioned
        self.goal_features = goal_features
        self.init_margin = float(init_margin)
        self.terminate_on_success = terminate_on_success
        self.terminate_on_violation = terminate_on_violation
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / self.dt))}
        self.rho = self.task.rho
        self.epsilon = self.task.epsilon
        self._rule = self.task.step_rule(terminate_on_success, terminate_on_violation)

        n = self.robot.n
        self._n = n
        self._bounds = tuple(float(b) for b in self.robot.input_bounds)
        # what each action entry is multiplied by: the input bounds, and 1 for the task's channels (the path rate)
        self._action_bounds = self._bounds + (1.0,) * self.task.action_channels
        self._kinematics = self.robot.kinematics
        self._feasible = self.robot.feasible_set
        self._box_only = self._feasible.box_only
        self._geometry = self._kinematics.geometry
        self._scratch = [[0.0] * n for _ in range(7)]
        self._axle_offset = float(self.robot.axle_offset)
        self._action_size = len(self._action_bounds)
        self.action_space = spaces.Box(-1.0, 1.0, (self._action_size,), dtype=np.float32)
        low, high = layout.bounds(self.robot, stop_margin, self.path_following, goal_features)
        flat_layout = observation_layout(n, self.path_following, goal_features=goal_features)
        self._flat_layout = flat_layout
        #: Names to slices of the observation vector (of the ``Dict``'s ``observation`` when goal-conditioned).
        self.observation_layout = observation_layout(n, self.path_following, self.goal_conditioned, goal_features)
        flat = spaces.Box(low, high, dtype=np.float32)
        if self.goal_conditioned:
            keep = self.observation_layout.flat_indices
            self._kept = operator.itemgetter(*keep.tolist())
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
        self._renderer: Renderer | None = None
        self._episode: Any = None  # the task's state this episode (tasks.ReachEpisode, tasks.PathEpisode)
        self._initial_condition: dict[str, Any] = {}
        # why step() needs a reset first (None while an episode runs)
        self._ended: str | None = "reset() has not been called yet"

    def _check_extents(self, stop_margin: float) -> None:
        """Refuse a robot whose sampled starts or motion could leave what the observation space holds."""
        robot = self.robot
        prismatic = sum(1 for joint in robot.joints if not joint.is_revolute)
        extent = robot.reach + abs(robot.axle_offset) + prismatic * stop_margin
        if extent > EXTENT_BOUND:
            raise ValueError(
                f"robot {robot.name!r} reaches up to {extent:.6g} m from p_m (reach + |axle_offset| + the prismatic "
                f"stops' overshoot), more than {EXTENT_BOUND:g} m"
            )

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        request = self._reset_request(options)  # everything checked before anything changes
        generator = self._np_random
        saved = (generator, self._np_random_seed, None if generator is None else generator.bit_generator.state)
        simulator = self.simulator.snapshot()
        try:
            observation, info = self._start(seed, request)
        except Exception:
            # a draw that finds no start (see goal_clearance): the robot was placed and the generator drawn from
            self.simulator.restore(simulator)
            self._np_random, self._np_random_seed, state = saved
            if generator is not None and state is not None:
                generator.bit_generator.state = state
            raise
        if self.render_mode == "human":
            self.render()
        return observation, info

    # The start's draws, in their fixed order; the vector env draws each row's start with these too.
    def draw_placement(self, rng: np.random.Generator, request: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """``(base_pose, q)`` of a new episode: the request's, else drawn (pose first, then ``q``)."""
        base_pose, q = request.get("base_pose"), request.get("q")
        if base_pose is None:
            base_pose = np.array((rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), rng.uniform(-math.pi, math.pi)))
        if q is None:
            q = self._feasible.sample(rng, self.init_margin)
        return base_pose, q

    def start_task(self, rng: np.random.Generator, request: Mapping[str, Any], measure: tuple):
        """The task's start (its draws, after the robot's) from the placed robot's ``measure`` (:meth:`_read_state`)."""
        x, y, theta = measure[0]
        joint = self._kinematics.joint_position(x, y, theta)
        return self.task.start(rng, request, measure[2], joint, self.robot.reach)

    def _start(self, seed: int | None, request: dict[str, Any]):
        """Seed, draw what ``request`` leaves open (in a fixed order) and place the robot.

        The env's own attributes change only after the last step that can
        fail, so :meth:`reset` undoes a failure by restoring the simulator and
        the generator alone.
        """
        super().reset(seed=seed)
        rng = self.np_random
        base_pose, q = self.draw_placement(rng, request)
        self.simulator.reset(base_pose, q)
        measure = self._read_state()
        episode = self.start_task(rng, request, measure)
        # nothing below fails: commit the episode's start
        self._time = 0.0
        self._measure = measure
        self._episode = episode
        self._goal = episode.goal
        self._initial_condition = {
            "base_pose": [float(v) for v in measure[0]],
            "q": [float(v) for v in measure[1]],
            **episode.condition(),
        }
        self._distance = self._goal_distance()
        self._ended = None
        jpinv, margin = measure[3:]
        success = is_success(self._distance, self.task.success_tolerance, self.path_following, 0.0, episode.length)
        info = self._info(0.0, 0.0, 0.0, self._distance, jpinv > self.rho, margin < self.epsilon, success)
        info["initial_condition"] = {key: value for key, value in self._initial_condition.items()}
        return self._observation(), info

    def step(self, action):
        if self._ended is not None:
            raise ResetNeeded(f"step() needs reset() first: {self._ended}")
        u = self._scaled_action(action)
        rate = u.pop() if self.path_following else 0.0  # the task's channel
        self.simulator.step(u, self.dt)
        self._time += self.dt
        error = self.simulator.physics_error
        if error is None:
            measure = self._read_state()
            x, y, _ = measure[0]
            if _WORKSPACE_LOW <= x <= WORKSPACE_BOUND and _WORKSPACE_LOW <= y <= WORKSPACE_BOUND:
                self._measure = measure
            else:  # the observation keeps the last state inside, as after a physics error
                error = f"the platform left the workspace |x|, |y| <= {WORKSPACE_BOUND:g} m at p_m = ({x:.6g}, {y:.6g})"
        episode = self._episode
        advance = episode.advance(rate, self.dt)
        self._goal = episode.goal
        _, _, (ex, ey), jpinv, margin = self._measure
        gx, gy = self._goal
        distance = goal_distance(ex, ey, gx, gy)
        reward_task, reward_singularity, reward_constraint, reward, singular, close, success, terminated = step_outcome(
            self._rule, distance, self._distance, jpinv, margin, advance, episode.arc, episode.length, self.dt
        )
        self._distance = distance
        info = self._info(reward_task, reward_singularity, reward_constraint, distance, singular, close, success)
        truncated = False
        if error is not None:
            info["physics_error"] = error
            truncated = True
            self._ended = f"the env truncated the episode ({error})"
        elif terminated:
            self._ended = "the episode terminated (success)" if success else "the episode terminated"
        observation = self._observation()
        if self.goal_conditioned:
            # HER recomputes rewards from the float32 goals: use exactly those here too
            reward = self.task.step_reward(observation["achieved_goal"], observation["desired_goal"], singular, close)
            info["reward_task"] = reward - reward_singularity - reward_constraint
        if self.render_mode == "human":
            self.render()
        return observation, reward, bool(terminated), truncated, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        state = self.render_state()
        if self._renderer is None:
            self._renderer = Renderer(
                self.robot,
                mode=self.render_mode,
                fps=self.metadata["render_fps"],
                width=self.width,
                height=self.height,
            )
        return self._renderer.render(state)

    def render_state(self) -> dict[str, Any]:
        """What a renderer draws: pose, ``q``, end effector, set-point, thresholds."""
        if not self._measure:
            raise ResetNeeded("render() and render_state() need reset() first: there is no state yet")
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
            **self._episode.render_state(),
        }

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.simulator.close()

    # ------------------------------------------------------------- helpers
    def _reset_request(self, options) -> dict[str, Any]:
        """The checked reset options (arrays, or ``None`` where the start is drawn); nothing is changed."""
        if options is None:
            options = {}
        if not isinstance(options, Mapping):
            raise ValueError(f"reset options must be a dict, got {format_value(options)}")
        allowed = {"base_pose", "q", *self.task.reset_keys}
        unknown = sorted(str(key) for key in options if key not in allowed)
        if unknown:
            raise ValueError(f"reset options may hold {sorted(allowed)}, got unknown keys {unknown}")
        request = {"base_pose": option_vector(options, "base_pose", 3), "q": option_vector(options, "q", self._n)}
        if request["base_pose"] is not None:
            check_in_workspace("base_pose", request["base_pose"][:2])
        request.update(self.task.request(options))
        return request

    def _scaled_action(self, action) -> list[float]:
        """The action clipped to ``[-1, 1]`` and scaled by the input bounds; ``ValueError`` for a bad one."""
        size = self._action_size
        try:
            values = action.tolist() if isinstance(action, np.ndarray) else np.asarray(action, dtype=float).tolist()
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"action must be {size} numbers, got {format_value(action)}") from None
        if not isinstance(values, list) or len(values) != size or isinstance(values[0], list):
            raise ValueError(f"action must have shape ({size},), got {np.shape(action)}")
        u = []
        for value, bound in zip(values, self._action_bounds):
            try:
                finite = math.isfinite(value)
            except TypeError:  # text or None in an object array
                raise ValueError(f"action must be {size} numbers, got {format_value(action)}") from None
            except OverflowError:  # an integer beyond the float range in an object array
                finite = False
            if not finite:
                raise ValueError(f"action must be finite, got {format_value(values)}")
            u.append(clip_scale(value, bound))
        return u

    def _read_state(self) -> tuple:
        """Measure everything reported from the simulator's state, in model coordinates."""
        x, y, theta = self.simulator.base_pose
        q = self.simulator.q
        fx, fy, jpinv = measure(q, theta, self._geometry, self._scratch)
        jx, jy = joint_position(x, y, theta, self._axle_offset)
        feasible = self._feasible
        if self._box_only:
            margin = box_margin(q, feasible.box_index, feasible.box_lower, feasible.box_upper)
        else:
            margin = feasible.margin(q)
        return (x, y, theta), q, (jx + fx, jy + fy), jpinv, margin

    def _goal_distance(self) -> float:
        ee = self._measure[2]
        return goal_distance(ee[0], ee[1], self._goal[0], self._goal[1])

    def _observation(self):
        (x, y, theta), q, (ex, ey), jpinv, margin = self._measure
        gx, gy = self._goal
        flat = self._flat_layout
        out = [0.0] * flat.size
        layout.write_observation(out, x, y, theta, q, ex, ey, gx, gy, jpinv, margin)
        self._episode.write_tail(out, self._n)
        if self.goal_features:
            layout.write_goal_features(out, flat["goal_direction"].start, theta, ex, ey, gx, gy)
        if not self.goal_conditioned:
            return np.array(out, dtype=np.float32)
        return {
            "observation": np.array(self._kept(out), dtype=np.float32),
            "achieved_goal": np.array(out[flat["ee_pos"]], dtype=np.float32),
            "desired_goal": np.array(out[flat["goal"]], dtype=np.float32),
        }

    def _info(
        self,
        reward_task: float,
        reward_singularity: float,
        reward_constraint: float,
        distance: float,
        singular: bool,
        close: bool,
        success: bool,
    ) -> dict:
        """The step's info; ``singular`` is ``||J^dagger|| > rho`` and ``close`` is ``d(q, F^c) < epsilon``."""
        base_pose, q, ee, jpinv, margin = self._measure
        info = {
            "q": np.array(q),
            "base_pose": np.array(base_pose),
            "ee_pos": np.array(ee),
            "goal": None,  # the task's (below), in this place of the dict
            "distance": distance,
            "jpinv_norm": jpinv,
            "joint_margin": margin,
            "is_success": success,
            # Safety-Gymnasium costs: one indicator per constraint, and their union
            "cost": 1.0 if singular or close else 0.0,
            "cost_singularity": 1.0 if singular else 0.0,
            "cost_joint_limit": 1.0 if close else 0.0,
            "time": self._time,
            "reward_task": reward_task,
            "reward_singularity": reward_singularity,
            "reward_constraint": reward_constraint,
        }
        return self._episode.info(info, distance)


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
