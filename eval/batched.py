"""Many episodes of one policy stepped as one batch through the env id's native vector env.

:func:`run_batch` is :func:`mobman.eval.runner.run_episode` for a list of
initial conditions at once.  One :class:`~mobman.envs.vector.MobileManipulatorVectorEnv`
with ``num_envs`` rows holds up to ``num_envs`` episodes; the policy's
``predict`` is called once per step on the rows that are running, with each
row's ``episode_start``, and one :class:`~mobman.eval.records.BatchRecorder`
writes the batched ``info`` and actions of each step into its columns (one
array operation per recorded entry, no per-row ``info`` dict), the same
recorder ``run_episode`` uses with one row.  When a row's
episode ends, its record is finished and the row takes the next condition
(a reset of that row alone, ``options["reset_mask"]``, with the condition's
seed and reset options), so the batch stays full until the conditions run
out.  The records equal those of ``run_episode`` field by field: each row of
the vector env equals a single env for the same seed, options and actions,
and the policies batched here compute each row alone.

Rows whose episode ended and that have no condition left are not recorded
any more: mobman's vector env holds them (``hold``: neither stepped nor
reset again), another vector env resets them by itself at the next step
(``AutoresetMode.NEXT_STEP``) and steps them with zero actions; either way
they are left out of ``predict`` where the policy's state allows (``None``,
or an array with one row per env).

``compute_ns`` of every action is the CPU time of the ``predict`` call that
chose it divided by the number of rows that call served, so
``us_per_action`` is a batch's cost per action, not the latency of one call.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, cast

import numpy as np

from mobman.controllers.base import ModeCodes
from mobman.envs.observation import batch_rows
from mobman.eval.records import BatchRecorder, EpisodeRecord
from mobman.eval.suite import InitialCondition


def vector_entry_point(env_id: str) -> Any:
    """The ``vector_entry_point`` registered for ``env_id`` (a registered id or ``module:id``), else ``None``."""
    from mobman.envs.ids import resolve_env_id

    return resolve_env_id(env_id).vector_entry_point


def make_vector_env(env_id: str, env_kwargs: Mapping[str, Any] | None, num_envs: int):
    """The native vector env of ``env_id`` with ``num_envs`` rows and ``NEXT_STEP`` autoreset.

    ``env_kwargs`` are those of ``gym.make`` (``max_episode_steps`` included).

    Raises
    ------
    ValueError
        If ``env_id`` registers no ``vector_entry_point`` or the vector env
        refuses the keyword arguments.
    """
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode

    from mobman.envs.ids import resolve_env_id

    spec = resolve_env_id(env_id)
    if spec.vector_entry_point is None:
        raise ValueError(f"env {env_id} registers no vector_entry_point; run it one episode at a time")
    try:
        return gym.make_vec(
            spec.id,
            num_envs=int(num_envs),
            vectorization_mode="vector_entry_point",
            autoreset_mode=AutoresetMode.NEXT_STEP,
            **dict(env_kwargs or {}),
        )
    except (TypeError, gym.error.Error) as error:
        raise ValueError(f"the vector env of {env_id} cannot be built: {error}") from None


class _RowResets:
    """Resets rows of a vector env to initial conditions: their seeds and reset options.

    The options go to ``reset`` as object arrays with one entry per env,
    kept from call to call: an entry holds the very value a single env's
    ``reset`` gets (:meth:`InitialCondition.reset_options`), and the rows
    outside ``reset_mask`` are not read, so a reset of a few rows costs no
    pass over the others.
    """

    def __init__(self, vector_env: Any) -> None:
        self.vector_env = vector_env
        self.num_envs = vector_env.num_envs
        self.columns: dict[tuple[str, ...], dict[str, np.ndarray]] = {}

    def reset(self, rows: Sequence[int], conditions: Sequence[InitialCondition], first: bool = False):
        """Reset ``rows`` to ``conditions`` (one each); the observations and ``(rows, info)`` of every reset call.

        Rows are reset in groups with the same option names (the conditions
        of one suite share them), one ``reset`` call each, whose batched
        ``info`` holds the reset info of that group's rows; ``first`` resets
        every env at once, as the vector env's first reset must.
        """
        N = self.num_envs
        groups: dict[tuple[str, ...], list[tuple[int, dict[str, Any], int]]] = {}
        for row, condition in zip(rows, conditions):
            options = condition.reset_options()
            groups.setdefault(tuple(sorted(options)), []).append((row, options, condition.seed))
        if first and len(groups) > 1:
            raise ValueError("the first conditions of a batch need the same reset option names")
        infos = []
        observation = None
        for names, members in groups.items():
            if names not in self.columns:
                self.columns[names] = {name: np.full(N, None, dtype=object) for name in names}
                for name, column in self.columns[names].items():
                    for row in range(N):  # rows outside the mask: any valid value
                        column[row] = members[0][1][name]
            columns = self.columns[names]
            mask = np.zeros(N, dtype=np.bool_)
            seeds: list[int | None] = [None] * N
            for row, options, seed in members:
                mask[row] = True
                seeds[row] = seed
                for name in names:
                    columns[name][row] = options[name]
            request = dict(columns) if first else {**columns, "reset_mask": mask}
            observation, info = self.vector_env.reset(seed=seeds, options=request)
            infos.append(([row for row, _, _ in members], info))
        return observation, infos


def in_order(
    results: Iterator[tuple[InitialCondition, EpisodeRecord]], conditions: Sequence[InitialCondition]
) -> Iterator[tuple[InitialCondition, EpisodeRecord]]:
    """``results`` of :func:`run_batch` in the order of ``conditions``, each as soon as those before it are in.

    The conditions' indices must be distinct.
    """
    waiting: dict[int, tuple[InitialCondition, EpisodeRecord]] = {}
    position = 0
    for condition, record in results:
        waiting[condition.index] = (condition, record)
        while position < len(conditions) and conditions[position].index in waiting:
            yield waiting.pop(conditions[position].index)
            position += 1
    if waiting or position != len(conditions):
        raise RuntimeError(f"the batch ended {len(conditions) - position} episodes short")


def _reports_of_rows(descriptions: Sequence | ModeCodes | None, index: np.ndarray) -> Sequence | ModeCodes | None:
    """The reports of rows ``index`` of a batch's mode reports."""
    if descriptions is None:
        return None
    if isinstance(descriptions, ModeCodes):
        return descriptions._replace(codes=descriptions.codes[index])
    return [descriptions[r] for r in index.tolist()]


def _rows_of_state(state: Any, num_envs: int) -> bool:
    """Whether ``state`` can be cut to a subset of rows: ``None``, or an array with one row per env."""
    return state is None or (isinstance(state, np.ndarray) and state.ndim >= 1 and state.shape[0] == num_envs)


def run_batch(
    vector_env: Any,
    policy: Any,
    conditions: Sequence[InitialCondition],
    describe: Callable | None = None,
) -> Iterator[tuple[InitialCondition, EpisodeRecord]]:
    """Play ``policy`` from every condition in ``vector_env``; yield ``(condition, record)`` as episodes end.

    Parameters
    ----------
    vector_env:
        A native vector env of the id (:func:`make_vector_env`, ``NEXT_STEP``
        autoreset); its ``max_episode_steps`` ends episodes as ``TimeLimit``
        does.  At most ``num_envs`` episodes run at once.
    policy:
        A policy whose ``predict`` takes a batch ``(rows, obs_dim)`` with
        one row of ``state`` per env and per-row ``episode_start``, and
        computes each row alone (see :func:`mobman.eval.policies.predicts_batches`).
    conditions:
        The starts, in the order they are taken; records come back in the
        order their episodes end.
    describe:
        The policy's per-row mode reports of a ``state`` (:func:`mobman.eval.policies.batch_describer`:
        ``policy.mode_codes`` or ``policy.describe``), or ``None`` for a policy without modes.
    """
    N = vector_env.num_envs
    pending = deque(conditions)
    if not pending:
        return
    if len(pending) < N:
        raise ValueError(f"a batch of {N} rows needs at least {N} conditions, got {len(pending)}")
    action_dim = vector_env.single_action_space.shape[0]
    recorder = BatchRecorder(N, capacity=getattr(vector_env, "max_episode_steps", None) or 64)
    initial = [pending.popleft() for _ in range(N)]
    running: list[InitialCondition | None] = list(initial)
    is_running = np.ones(N, dtype=np.bool_)
    resets = _RowResets(vector_env)
    observation, infos = resets.reset(range(N), initial, first=True)
    for rows, info in infos:
        recorder.observe_rows(info, rows)
    episode_start = np.ones(N, dtype=np.bool_)
    state = None
    actions = np.zeros((N, action_dim), dtype=np.float32)
    # CPU time, as run_episode measures it
    clock = time.process_time_ns
    predict, step = policy.predict, vector_env.step
    hold = getattr(vector_env.unwrapped, "hold", None)  # mobman's vector env; others step idle rows on
    live = None  # the running rows' indices; None: every row
    while True:
        if live is None or not _rows_of_state(state, N):
            began = clock()
            action, state = predict(observation, state=state, episode_start=episode_start, deterministic=True)
            elapsed = clock() - began
            served = N
            chosen = np.array(action)
            descriptions = describe(state) if describe is not None else None
            actions[:] = chosen
            if live is not None:
                actions[~is_running] = 0.0
                chosen = chosen[live]
                descriptions = _reports_of_rows(descriptions, live)
        else:
            part = None if state is None else state[live]
            began = clock()
            action, part = predict(
                batch_rows(observation, live), state=part, episode_start=episode_start[live], deterministic=True
            )
            elapsed = clock() - began
            served = len(live)
            chosen = np.array(action)
            if part is not None:
                if state is None:
                    state = np.zeros((N, *np.shape(part)[1:]), dtype=np.asarray(part).dtype)
                state[live] = part
            descriptions = describe(part) if describe is not None else None
            actions[live] = chosen
        recorder.act_rows(live, chosen, descriptions, elapsed / served)
        episode_start[:] = False
        observation, _, terminated, truncated, info = step(actions)
        recorder.observe_rows(info, live)
        ended = np.flatnonzero((terminated | truncated) & is_running).tolist()
        if not ended:
            continue
        for row in ended:
            # an ended row is a running one, so it has its condition
            yield (
                cast(InitialCondition, running[row]),
                recorder.finish_row(row, bool(terminated[row]), bool(truncated[row])),
            )
            running[row] = None
        is_running[ended] = False
        rows = ended[: len(pending)]
        if rows:
            taken = [pending.popleft() for _ in rows]
            observation, infos = resets.reset(rows, taken)
            for reset_rows, info in infos:
                recorder.observe_rows(info, reset_rows)
            for row, condition in zip(rows, taken):
                running[row] = condition
            is_running[rows] = True
            episode_start[rows] = True
        idle = ended[len(rows) :]
        if idle and hold is not None and is_running.any():
            hold(idle)  # no episode left for them: the env neither steps nor autoresets them
        if is_running.all():
            live = None
            continue
        if not is_running.any():
            return
        live = np.flatnonzero(is_running)
        actions[~is_running] = 0.0
