"""The native vector env: N robots of one id stepped as one batch (Gymnasium's ``vector_entry_point``)."""

from __future__ import annotations

import inspect
import math
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from mobman.envs.mobile_manipulator import GoalConditionedMobileManipulatorEnv, MobileManipulatorEnv, make_simulator
from mobman.envs.observation import WORKSPACE_BOUND, batch_rows
from mobman.envs.robot import format_value
from mobman.envs.tasks import goal_distance, is_success

#: Keyword arguments of the vector env itself (the rest are the single env's).
VECTOR_KWARGS = ("num_envs", "max_episode_steps", "autoreset_mode", "render_envs")


class MobileManipulatorVectorEnv(VectorEnv):
    r"""``num_envs`` copies of :class:`~mobman.envs.mobile_manipulator.MobileManipulatorEnv` stepped as one batch.

    ## Description
    The same robot, task and backend as the single env, for ``num_envs``
    robots at once: ``gym.make_vec(id, num_envs=N)`` (the default
    vectorisation of every mobman id, ``vectorization_mode="vector_entry_point"``).
    On the ``"kinematic"`` backend the model's kernels
    (:mod:`mobman.envs.batched`, the same functions the single env calls)
    run compiled over all rows; on ``"pymunk"`` each robot has its own
    Chipmunk space in this process and the measurement, reward and
    observation are batched.  For the same seeds and actions every row
    equals a single env stepped alone (the tests compare whole episodes).

    ## Spaces
    ``single_observation_space`` and ``single_action_space`` are the single
    env's; ``observation_space`` and ``action_space`` batch them (leading
    axis ``num_envs``).

    ## Episodes
    Truncated after ``max_episode_steps`` (the spec's, given by
    ``gym.make_vec``), as ``TimeLimit`` does.  ``autoreset_mode``:
    ``NEXT_STEP`` (default; the step after an episode ends resets that row
    and ignores its action, reward 0) or ``SAME_STEP`` (the row is reset in
    the step that ends it; the last observation and info are in
    ``info["final_obs"]`` and ``info["final_info"]``), as in Gymnasium's own
    vector envs.

    ## Reset
    ``reset(seed=s)`` seeds env ``i`` with ``s + i``, a list seeds each env;
    ``options`` holds the single env's reset options with a leading batch
    axis (``base_pose`` ``(N, 3)``, ``q`` ``(N, n)``, ``goal`` ``(N, 2)``,
    ``path_origin`` ``(N, 2)``, ``path_angle`` ``(N,)``) and ``reset_mask``
    ``(N,)`` to reset only some envs.  Every option is checked before any
    env changes.

    ## Info
    A dict of arrays with the ``_key`` masks of Gymnasium's vector envs;
    the keys are the single env's.

    ## Held rows
    :meth:`hold` stops rows until their next reset (neither stepped nor
    autoreset): the evaluation harness holds the rows of a batch that have
    no episode left to play.

    ## Arguments
    ``num_envs`` (a positive integer), ``max_episode_steps``,
    ``autoreset_mode``, ``render_envs`` (indices of the envs ``render()``
    draws, default all) and every keyword of the single env
    (``render_mode`` ``"rgb_array"`` only).

    Bad input: a batch of actions of the wrong shape, or with NaN or
    infinite entries, raises ``ValueError`` naming the rows, and nothing is
    stepped.
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}
    single_env_class: type[MobileManipulatorEnv] = MobileManipulatorEnv

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        render_envs: Sequence[int] | None = None,
        **kwargs: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {format_value(num_envs)}")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, (int, np.integer))
        ):
            raise ValueError(
                f"max_episode_steps must be a positive integer or None, got {format_value(max_episode_steps)}"
            )
        if max_episode_steps is not None and max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be a positive integer or None, got {max_episode_steps}")
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            modes = [mode.value for mode in AutoresetMode]
            raise ValueError(f"autoreset_mode must be one of {modes}, got {autoreset_mode!r}") from None
        accepted = set(inspect.signature(MobileManipulatorEnv.__init__).parameters) - {"self"}
        unknown = sorted(str(key) for key in kwargs if key not in accepted)
        if unknown:
            raise ValueError(f"unknown keyword arguments {unknown} (accepted: {sorted(accepted | set(VECTOR_KWARGS))})")
        render_mode = kwargs.get("render_mode")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"the vector env renders render_mode='rgb_array' only, got {render_mode!r}")
        # the single env checks every argument; it also draws each start and renders a row
        self._template = self.single_env_class(**kwargs)
        template = self._template
        self.num_envs = int(num_envs)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.render_mode = render_mode
        self.render_envs = self._check_render_envs(render_envs)
        self.metadata = {**self.metadata, "render_fps": template.metadata["render_fps"]}
        self.metadata["autoreset_mode"] = self.autoreset_mode
        self.single_observation_space = template.observation_space
        self.observation_layout = template.observation_layout
        self.single_action_space = template.action_space
        self._action_size = int(np.prod(template.action_space.shape or ()))
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.robot = template.robot
        self.task = template.task
        self.backend = template.backend
        self.dt = template.dt
        self.path_following = template.path_following
        self.goal_conditioned = template.goal_conditioned

        from mobman.envs import batched  # numba: imported by the vector env only

        self._batched = batched
        robot, N, n = self.robot, self.num_envs, self.robot.n
        self._n = n
        self._geometry = robot.kinematics.geometry.arrays()
        self._axle_offset = float(robot.axle_offset)
        feasible = robot.feasible_set
        self._feasible = feasible
        self._box_index = np.array(feasible.box_index, dtype=np.int64)
        self._lower = np.array(feasible.box_lower, dtype=np.float64)
        self._upper = np.array(feasible.box_upper, dtype=np.float64)
        simulator = template.simulator
        if self.backend == "kinematic":
            self._stop_lower = np.array(simulator._stop_lower)
            self._stop_upper = np.array(simulator._stop_upper)
            self._revolute = np.array(simulator._revolute, dtype=np.bool_)
            self._simulators = None
        else:
            options = kwargs.get("backend_options")
            self._simulators = [simulator] + [
                make_simulator(self.backend, robot, simulator.stop_margin, options) for _ in range(N - 1)
            ]
        self._action_bounds = np.array(template._action_bounds)
        self._rule = template._rule
        self._max_steps = 0 if self.max_episode_steps is None else self.max_episode_steps  # 0: no limit
        # the simulated state, and the state measured last inside the workspace
        self._pose = np.zeros((N, 3))
        self._q = np.zeros((N, n))
        self._measured_pose = np.zeros((N, 3))
        self._measured_q = np.zeros((N, n))
        self._ee = np.zeros((N, 2))
        self._jpinv = np.zeros(N)
        self._margin = np.zeros(N)
        # the task's state of every row (tasks.ReachBatch, tasks.PathBatch): its goals are the rows' goals
        self._tasks = self.task.batch(N)
        self._goal = self._tasks.goal
        self._distance = np.zeros(N)
        self._time = np.zeros(N)
        self._elapsed = np.zeros(N, dtype=np.int64)
        self._flat_size = template._flat_layout.size
        self._goal_features_at = template._flat_layout["goal_direction"].start if template.goal_features else None
        self._generators: list[np.random.Generator | None] = [None] * N
        self._seeds: list[int | None] = [None] * N
        self._autoreset = np.zeros(N, dtype=np.bool_)
        self._held = np.zeros(N, dtype=np.bool_)  # rows hold() stopped until their next reset
        self._started = False
        # scratch arrays of a step
        self._inside = np.zeros(N, dtype=np.bool_)
        self._stepped = np.zeros(N, dtype=np.bool_)

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | Sequence[int] | None = None, options: Mapping[str, Any] | None = None):
        """Reset every env, or those of ``options["reset_mask"]``; see the class docstring."""
        N = self.num_envs
        options = {} if options is None else options
        if not isinstance(options, Mapping):
            raise ValueError(f"reset options must be a dict, got {format_value(options)}")
        options = dict(options)
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(N, dtype=np.bool_)
        else:
            mask = np.asarray(mask)
            if mask.shape != (N,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({N},) with a true entry, "
                    f"got {format_value(mask)}"
                )
            if not self._started and not mask.all():
                raise ValueError("the first reset must reset every env (reset_mask all true)")
        seeds = self._row_seeds(seed)
        rows = np.flatnonzero(mask).tolist()
        if options:
            requests = {row: self._template._reset_request(self._row_options(options, row)) for row in rows}
        else:
            requests = dict.fromkeys(rows, self._template._reset_request({}))
        infos = self._reset_rows(rows, seeds, requests)({})
        self._started = True
        self._autoreset[mask] = False
        self._held[mask] = False
        observations = self._observations()
        return observations, infos

    def step(self, actions):
        """Step every env one control period; see the class docstring for autoreset and the info."""
        if not self._started:
            raise ResetNeeded("step() needs reset() first: there is no state yet")
        u = self._scaled_actions(actions)  # checked before anything changes
        N = self.num_envs
        resetting = self._autoreset.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(N, np.bool_)
        if self.autoreset_mode == AutoresetMode.DISABLED and self._autoreset.any():
            rows = np.flatnonzero(self._autoreset).tolist()
            raise ResetNeeded(f"envs {rows} ended their episodes: reset them (options['reset_mask']) before step()")
        stepped = self._stepped
        np.logical_not(resetting | self._held, out=stepped)
        # NEXT_STEP: the rows that ended last step start again instead of stepping (nothing of theirs steps)
        pending = None
        if resetting.any():
            rows = np.flatnonzero(resetting).tolist()
            request = self._template._reset_request({})
            pending = self._reset_rows(rows, [None] * N, dict.fromkeys(rows, request))
        rate = u[:, -1] if self.path_following else None  # the task's channel
        errors = self._advance(stepped, u)
        tasks = self._tasks
        advance = tasks.advance(stepped, rate, self.dt)
        task = self.task
        reward_task, reward_singularity, reward_constraint, reward = (np.empty(N) for _ in range(4))
        singular, close, success, terminated, truncated = (np.empty(N, dtype=np.bool_) for _ in range(5))
        self._batched.outcome_rows(
            stepped, self._ee, self._goal, self._distance, self._jpinv, self._margin, advance, tasks.arc, tasks.length,
            self.dt, self._rule, self._elapsed, self._max_steps, self._time, reward_task, reward_singularity,
            reward_constraint, reward, singular, close, success, terminated, truncated,
        )  # fmt: skip
        for row in errors:
            truncated[row] = True
        observations = self._observations()
        if self.goal_conditioned:
            # HER recomputes rewards from the float32 goals: so does the single env, and so here
            relabelled = task.compute_reward(observations["achieved_goal"], observations["desired_goal"], None)
            relabelled = relabelled - task.singularity_penalty * singular - task.constraint_penalty * close
            reward = np.where(stepped, relabelled, 0.0)
            reward_task = np.where(stepped, relabelled - reward_singularity - reward_constraint, 0.0)
        infos = self._step_infos(stepped, reward_task, reward_singularity, reward_constraint, singular, close, success)
        for row, error in errors.items():
            infos = self._add_info(infos, {"physics_error": error}, row)
        ended = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and ended.any():
            rows = np.flatnonzero(ended).tolist()
            for row in rows:
                final_obs = batch_rows(observations, row, copy=True)
                final = {"final_obs": final_obs, "final_info": self._row_info(infos, row)}
                infos = self._add_info(infos, final, row)
            request = self._template._reset_request({})
            infos = self._reset_rows(rows, [None] * N, dict.fromkeys(rows, request))(infos)
            observations = self._observations(rows, into=observations)
        if pending is not None:
            infos = pending(infos)
        self._autoreset = ended if self.autoreset_mode != AutoresetMode.SAME_STEP else np.zeros(N, np.bool_)
        return observations, reward, terminated, truncated, infos

    def hold(self, rows: Sequence[int] | np.ndarray) -> None:
        """Stop stepping ``rows`` until their next ``reset``: a batch whose rows have run out of episodes.

        A held row is neither stepped nor autoreset: its observation stays
        the last one, its reward is 0, its flags are false and its step info
        is masked out.  The other rows step as before.

        Raises
        ------
        ResetNeeded
            Before the first ``reset``.
        ValueError
            For an index that is not an env's, naming it (nothing is held).
        """
        if not self._started:
            raise ResetNeeded("hold() needs reset() first: there is no state yet")
        index = np.asarray(rows)
        if index.ndim != 1 or (index.size and not np.issubdtype(index.dtype, np.integer)):
            raise ValueError(f"rows must be env indices, got {format_value(rows)}")
        bad = [int(row) for row in index.tolist() if not 0 <= row < self.num_envs]
        if bad:
            raise ValueError(f"rows {bad} are not envs of this batch of {self.num_envs}")
        self._held[index] = True
        self._autoreset[index] = False

    def render(self):
        """Frames (``rgb_array``) of the envs in ``render_envs``, a tuple in that order."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if not self._started:
            raise ResetNeeded("render() needs reset() first: there is no state yet")
        frames = []
        for row in self.render_envs:
            self._load_template(row)
            frames.append(self._template.render())
        return tuple(frames)

    def close_extras(self, **kwargs: Any) -> None:
        self._template.close()
        for simulator in self._simulators or []:
            simulator.close()

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """Each env's attribute ``name``, as Gymnasium's ``SyncVectorEnv.get_attr``.

        ``np_random`` is each env's own generator (drawn where an env has none
        yet); any other name is the single env's attribute, the same for
        every env.
        """
        if name == "np_random":
            for row, generator in enumerate(self._generators):
                if generator is None:
                    self._generators[row], self._seeds[row] = seeding.np_random()
            return tuple(self._generators)
        return tuple(getattr(self._template, name) for _ in range(self.num_envs))

    def set_attr(self, name: str, values: Any) -> None:
        """Set each env's ``np_random`` (one generator per env, or one for all); other attributes are refused."""
        if name != "np_random":
            raise ValueError(f"the vector env sets np_random only (the envs share their settings), got {name!r}")
        if isinstance(values, np.random.Generator):
            values = [values] * self.num_envs
        values = list(values)
        if len(values) != self.num_envs or not all(isinstance(v, np.random.Generator) for v in values):
            raise ValueError(f"np_random must be {self.num_envs} numpy Generators, got {format_value(values)}")
        self._generators = values
        self._seeds = [None] * self.num_envs

    def compute_reward(self, achieved_goal, desired_goal, info):
        """The task's vectorised reward (goal-conditioned ids): :meth:`mobman.envs.tasks.ReachTask.compute_reward`."""
        return self.task.compute_reward(achieved_goal, desired_goal, info)

    # ------------------------------------------------------------ helpers
    def _check_render_envs(self, render_envs) -> tuple[int, ...]:
        if render_envs is None:
            return tuple(range(self.num_envs))
        try:
            indices = tuple(int(i) for i in render_envs)
        except (TypeError, ValueError):
            raise ValueError(f"render_envs must be env indices, got {format_value(render_envs)}") from None
        bad = [i for i in indices if not 0 <= i < self.num_envs]
        if bad or not indices:
            raise ValueError(f"render_envs must be indices in [0, {self.num_envs}), got {list(indices)}")
        return indices

    def _row_seeds(self, seed) -> list[int | None]:
        N = self.num_envs
        if seed is None:
            return [None] * N
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(N)]
        if isinstance(seed, Sequence) and len(seed) == N:
            seeds = list(seed)
            if all(s is None or (isinstance(s, (int, np.integer)) and not isinstance(s, bool)) for s in seeds):
                return [None if s is None else int(s) for s in seeds]
        raise ValueError(f"seed must be None, an integer or {N} integers, got {format_value(seed)}")

    def _row_options(self, options: Mapping[str, Any], row: int) -> dict[str, Any]:
        picked: dict[str, Any] = {}
        for key, value in options.items():
            if value is None:
                picked[key] = None
                continue
            array = np.asarray(value, dtype=object)
            if array.ndim == 0 or array.shape[0] != self.num_envs:
                raise ValueError(
                    f"reset option {key!r} must have a leading axis of num_envs={self.num_envs}, "
                    f"got shape {np.shape(value)}"
                )
            picked[key] = value[row]
        return picked

    def _reset_rows(self, rows, seeds, requests):
        """Draw and place each row's start; commit only when all succeed (a failure restores the generators).

        Returns the function that writes the rows' reset info into a batch info (from their state then, so it
        may run after other rows have stepped).
        """
        saved = [(self._generators[row], self._seeds[row]) for row in rows]
        states = [None if g is None else g.bit_generator.state for g, _ in saved]
        try:
            if self._simulators is None:
                return self._reset_kinematic_rows(rows, seeds, requests)
            return self._reset_simulated_rows(rows, seeds, requests)
        except Exception:
            for row, (generator, seed_value), state in zip(rows, saved, states):
                self._generators[row], self._seeds[row] = generator, seed_value
                if generator is not None:
                    generator.bit_generator.state = state
            raise

    def _row_generator(self, row: int, seed: int | None) -> np.random.Generator:
        """Row ``row``'s generator, seeded as ``gym.Env.reset(seed=seed)`` seeds a single env."""
        generator = self._generators[row]
        if seed is not None or generator is None:
            generator, self._seeds[row] = seeding.np_random(seed)
            self._generators[row] = generator
        return generator

    def _reset_kinematic_rows(self, rows, seeds, requests):
        """The single env's draws per row (its own ``draw_*`` methods, same order), placed and measured as a batch."""
        template, n, count = self._template, self._n, len(rows)
        generators = [self._row_generator(row, seeds[row]) for row in rows]
        pose, q = np.empty((count, 3)), np.empty((count, n))
        for k, row in enumerate(rows):
            pose[k], q[k] = template.draw_placement(generators[k], requests[row])
        self._batched.place_rows(pose, q, self._stop_lower, self._stop_upper, self._revolute)
        ee, jpinv, margin, inside = np.empty((count, 2)), np.empty(count), np.empty(count), np.empty(count, np.bool_)
        self._batched.measure_rows(
            np.ones(count, dtype=np.bool_), pose, q, math.inf, pose.copy(), q.copy(), self._geometry,
            self._axle_offset, self._box_index, self._lower, self._upper, self._feasible.box_only, ee, jpinv, margin,
            inside,
        )  # fmt: skip
        if not self._feasible.box_only:
            margin[:] = [self._feasible.margin(row_q) for row_q in q]
        episodes, conditions = [], []
        for k, row in enumerate(rows):
            measure = (tuple(pose[k].tolist()), None, tuple(ee[k].tolist()))
            episode = template.start_task(generators[k], requests[row], measure)
            episodes.append(episode)
            conditions.append({"base_pose": pose[k].tolist(), "q": q[k].tolist(), **episode.condition()})
        # nothing below fails: commit the rows' starts (the distance as the single env's reset takes it)
        goals = [episode.goal for episode in episodes]
        distance = [goal_distance(ex, ey, gx, gy) for (ex, ey), (gx, gy) in zip(ee.tolist(), goals)]
        self._commit_rows(rows, pose, q, ee, jpinv, margin, episodes, distance)
        return lambda infos: self._reset_infos(infos, rows, conditions)

    def _reset_infos(self, infos: dict[str, Any], rows: list[int], conditions: list[dict]) -> dict[str, Any]:
        """What the single env's reset info is for each row, written into the batch's info at ``rows``."""
        task = self.task
        length = self._tasks.length
        singular, close = self._jpinv[rows] > task.rho, self._margin[rows] < task.epsilon
        zeros = np.zeros(len(rows))
        values = {
            "q": self._measured_q[rows],
            "base_pose": self._measured_pose[rows],
            "ee_pos": self._ee[rows],
            "goal": self._goal[rows],
            "distance": self._distance[rows],
            "jpinv_norm": self._jpinv[rows],
            "joint_margin": self._margin[rows],
            "is_success": np.array(
                [
                    is_success(d, task.success_tolerance, self.path_following, 0.0, length)
                    for d in self._distance[rows].tolist()
                ],
                dtype=np.bool_,
            ),  # fmt: skip
            "cost": (singular | close).astype(np.float64),
            "cost_singularity": singular.astype(np.float64),
            "cost_joint_limit": close.astype(np.float64),
            "time": zeros,
            "reward_task": zeros,
            "reward_singularity": zeros,
            "reward_constraint": zeros,
        }
        self._tasks.info(values, rows, self._distance[rows], started=True)
        for key, value in values.items():
            array = infos.get(key)
            if array is None:
                array = infos[key] = np.zeros((self.num_envs, *value.shape[1:]), dtype=value.dtype)
            array[rows] = value
            mask = infos.get(f"_{key}")
            if mask is None:
                mask = infos[f"_{key}"] = np.zeros(self.num_envs, dtype=np.bool_)
            mask[rows] = True
        nested = infos.setdefault("initial_condition", {})
        for key in conditions[0]:
            if key == "path_angle":
                array = nested.setdefault(key, np.zeros(self.num_envs))
                array[rows] = [condition[key] for condition in conditions]
            else:
                array = nested.setdefault(key, np.full(self.num_envs, None, dtype=object))
                for row, condition in zip(rows, conditions):
                    array[row] = condition[key]
            nested.setdefault(f"_{key}", np.zeros(self.num_envs, dtype=np.bool_))[rows] = True
        infos.setdefault("_initial_condition", np.zeros(self.num_envs, dtype=np.bool_))[rows] = True
        return infos

    def _reset_simulated_rows(self, rows, seeds, requests):
        """Each row's start through the single env's own reset on that row's simulator."""
        template, simulators = self._template, self._simulators
        if simulators is None:
            raise RuntimeError("the kinematic backend has no simulators to reset")
        snapshots = [simulators[row].snapshot() for row in rows]
        starts = []
        try:
            for row in rows:
                template.simulator = simulators[row]
                template._np_random, template._np_random_seed = self._generators[row], self._seeds[row]
                if template._np_random is None and seeds[row] is None:
                    template._np_random, template._np_random_seed = seeding.np_random()
                _, info = template._start(seeds[row], requests[row])
                self._generators[row], self._seeds[row] = template._np_random, template._np_random_seed
                starts.append((row, self._save_template(), info))
        except Exception:
            for row, snapshot in zip(rows, snapshots):
                simulators[row].restore(snapshot)
            raise
        measures = [state for _, state, _ in starts]
        poses, qs, ees, jpinvs, margins = zip(*(measure for measure, _, _ in measures))
        _, episodes, distances = zip(*measures)
        self._commit_rows(rows, poses, qs, ees, jpinvs, margins, episodes, distances)
        row_infos = [info for _, _, info in starts]
        return lambda infos: self._merge_infos(infos, rows, row_infos)

    def _merge_infos(self, infos: dict[str, Any], rows: list[int], row_infos: list[dict]) -> dict[str, Any]:
        """What ``VectorEnv._add_info`` makes of each row's info, for many rows at once (same keys in each)."""
        for key, first in row_infos[0].items():
            values = [info[key] for info in row_infos]
            if isinstance(first, dict):
                array: Any = self._merge_infos(infos.get(key, {}), rows, values)
            else:
                array = infos.get(key)
                if array is None:
                    if type(first) in (int, float, bool) or issubclass(type(first), np.number):
                        array = np.zeros(self.num_envs, dtype=type(first))
                    elif isinstance(first, np.ndarray):
                        array = np.zeros((self.num_envs, *first.shape), dtype=first.dtype)
                    else:
                        array = np.full(self.num_envs, fill_value=None, dtype=object)
                if array.dtype == object:
                    for row, value in zip(rows, values):
                        array[row] = value
                else:
                    array[rows] = values
            mask = infos.get(f"_{key}")
            if mask is None:
                mask = np.zeros(self.num_envs, dtype=np.bool_)
            mask[rows] = True
            infos[key], infos[f"_{key}"] = array, mask
        return infos

    def _save_template(self) -> tuple:
        """The start the single env just drew: its measurement, the task's episode and the distance."""
        template = self._template
        return template._measure, template._episode, template._distance

    def _commit_rows(self, rows: list[int], pose, q, ee, jpinv, margin, episodes, distance) -> None:
        """Write the rows' new starts (one entry per row in each argument) into the batch arrays."""
        self._pose[rows], self._q[rows] = pose, q
        self._measured_pose[rows], self._measured_q[rows] = pose, q
        self._ee[rows], self._jpinv[rows], self._margin[rows] = ee, jpinv, margin
        self._tasks.commit(rows, episodes)
        self._distance[rows] = distance
        self._time[rows] = 0.0
        self._elapsed[rows] = 0

    def _load_template(self, row: int) -> None:
        """Put row ``row``'s state into the single env (to render it)."""
        template = self._template
        template._measure = (
            tuple(self._measured_pose[row].tolist()),
            tuple(self._measured_q[row].tolist()),
            tuple(self._ee[row].tolist()),
            float(self._jpinv[row]),
            float(self._margin[row]),
        )
        template._episode = self._tasks.episode(row)
        template._goal = template._episode.goal
        template._time = float(self._time[row])

    def _scaled_actions(self, actions) -> np.ndarray:
        size = self._action_size
        try:
            array = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(
                f"actions must be numbers of shape ({self.num_envs}, {size}), got {format_value(actions)}"
            ) from None
        if array.shape != (self.num_envs, size):
            raise ValueError(f"actions must have shape ({self.num_envs}, {size}), got {array.shape}")
        u = np.empty_like(array)
        if self._batched.scale_rows(array, self._action_bounds, u):
            rows = np.flatnonzero(~np.isfinite(array).all(axis=1)).tolist()
            raise ValueError(f"actions must be finite; rows {rows} are not: {array[rows].tolist()}")
        return u

    def _advance(self, stepped: np.ndarray, u: np.ndarray) -> dict[int, str]:
        """Step the simulators and measure the rows that stayed in the workspace; the rows' errors by index."""
        errors: dict[int, str] = {}
        if self._simulators is None:
            self._batched.advance_rows(
                stepped, self._pose, self._q, u, self.dt, self._stop_lower, self._stop_upper, self._revolute
            )
        else:
            for row in np.flatnonzero(stepped).tolist():
                simulator = self._simulators[row]
                simulator.step(u[row, : 2 + self._n].tolist(), self.dt)
                if simulator.physics_error is not None:
                    errors[row] = simulator.physics_error
                else:
                    self._pose[row] = simulator.base_pose
                    self._q[row] = simulator.q
        measurable = stepped
        if errors:
            measurable = stepped.copy()
            measurable[list(errors)] = False
        inside = self._inside
        box = self._feasible.box_only
        self._batched.measure_rows(
            measurable,
            self._pose,
            self._q,
            WORKSPACE_BOUND,
            self._measured_pose,
            self._measured_q,
            self._geometry,
            self._axle_offset,
            self._box_index,
            self._lower,
            self._upper,
            box,
            self._ee,
            self._jpinv,
            self._margin,
            inside,
        )
        if not inside[measurable].all():
            for row in np.flatnonzero(measurable & ~inside).tolist():
                x, y = self._pose[row, 0], self._pose[row, 1]
                errors[row] = (
                    f"the platform left the workspace |x|, |y| <= {WORKSPACE_BOUND:g} m at p_m = ({x:.6g}, {y:.6g})"
                )
        if not box:
            for row in np.flatnonzero(inside).tolist():
                self._margin[row] = self._feasible.margin(self._measured_q[row])
        return dict(sorted(errors.items()))

    def _observations(self, rows: list[int] | None = None, into=None):
        """The batch's observations (a fresh array the caller keeps), or only ``rows``' written ``into`` them."""
        index = slice(None) if rows is None else np.asarray(rows)
        flat = np.empty((self.num_envs if rows is None else len(rows), self._flat_size), dtype=np.float32)
        self._batched.observe_rows(
            flat, self._measured_pose[index], self._measured_q[index], self._ee[index], self._goal[index],
            self._jpinv[index], self._margin[index],
        )  # fmt: skip
        self._tasks.write_tail(flat, index, self._n)
        if self._goal_features_at is not None:
            self._batched.goal_features_rows(
                flat, self._goal_features_at, self._measured_pose[index], self._ee[index], self._goal[index]
            )
        observation: np.ndarray | dict[str, np.ndarray] = flat
        if self.goal_conditioned:
            fields = self._template._flat_layout
            observation = {
                "observation": flat[:, self.observation_layout.flat_indices],
                "achieved_goal": flat[:, fields["ee_pos"]].copy(),
                "desired_goal": flat[:, fields["goal"]].copy(),
            }
        if rows is None:
            return observation
        if isinstance(into, dict) and isinstance(observation, dict):
            for key, value in observation.items():
                into[key][index] = value
        else:
            into[index] = observation
        return into

    def _step_infos(self, stepped, reward_task, reward_singularity, reward_constraint, singular, close, success):
        mask = stepped.copy()
        infos: dict[str, Any] = {}

        def put(key: str, value: np.ndarray) -> None:
            # every step key is present in the same rows: one mask array serves them all
            infos[key], infos[f"_{key}"] = value, mask

        put("q", self._measured_q.copy())
        put("base_pose", self._measured_pose.copy())
        put("ee_pos", self._ee.copy())
        put("goal", self._goal.copy())
        put("distance", self._distance.copy())
        put("jpinv_norm", self._jpinv.copy())
        put("joint_margin", self._margin.copy())
        put("is_success", success)
        put("cost", (singular | close).astype(np.float64))
        put("cost_singularity", singular.astype(np.float64))
        put("cost_joint_limit", close.astype(np.float64))
        put("time", self._time.copy())
        put("reward_task", reward_task)
        put("reward_singularity", reward_singularity)
        put("reward_constraint", reward_constraint)
        task_values: dict[str, np.ndarray] = {}
        self._tasks.info(task_values, slice(None), self._distance.copy(), started=False)
        for key, value in task_values.items():
            put(key, value)
        if not mask.all():
            for key, value in list(infos.items()):
                if not key.startswith("_") and value.dtype != np.bool_:
                    value[~mask] = 0
        return infos

    def _row_info(self, infos: Mapping[str, Any], row: int) -> dict[str, Any]:
        """One env's info from the batch (what the single env's step returned)."""
        single: dict[str, Any] = {}
        for key, value in infos.items():
            if key.startswith("_") or key in ("final_obs", "final_info"):
                continue
            if not infos[f"_{key}"][row]:
                continue
            if isinstance(value, dict):
                single[key] = self._row_info(value, row)
                continue
            item = value[row]
            if isinstance(item, np.ndarray):
                single[key] = item.copy()
            elif isinstance(item, np.bool_):
                single[key] = bool(item)
            elif isinstance(item, np.floating):
                single[key] = float(item)
            else:
                single[key] = item
        return single


class GoalConditionedMobileManipulatorVectorEnv(MobileManipulatorVectorEnv):
    """The vector env of the goal-conditioned ids (``Dict`` observations, vectorised ``compute_reward``)."""

    single_env_class = GoalConditionedMobileManipulatorEnv
