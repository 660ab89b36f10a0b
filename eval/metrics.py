"""Per-episode metrics computed from an :class:`~mobman.eval.records.EpisodeRecord`.

This module is the one place where metrics are defined; it sees states,
actions and reported modes, never the policy that produced them.  States are
``s_0 .. s_T`` (``T + 1``), actions ``a_0 .. a_{T-1}`` (see
:mod:`mobman.eval.records`).  "Share of steps" means the share of the states
``s_1 .. s_T`` reached by the episode's ``T`` steps.  A value that is not
defined for an episode is ``nan`` (time to goal of a failure, mode metrics of
a policy without modes).

Task
    ``success``: ``||p_e - p*||`` below the env's success tolerance at some
    state within the time limit (0/1).  ``time_to_goal`` [s]: first such
    time.  ``final_error`` [m]: distance at ``s_T``.  ``initial_distance`` [m]:
    at ``s_0``.  ``path_ratio``: end-effector path length divided by the
    straight-line distance it gained on the set-point,
    ``||p_e(0) - p*|| - ||p_e(T) - p*||`` (>= 1; 1 is the paper's geodesic,
    a straight line toward ``p*``); ``nan`` if the episode gained nothing.
    For path following, ``p*`` is the moving reference ``r(s)`` and the
    distance is the tracking error; ``path_ratio`` is then ``nan`` (the
    straight line to a moving reference is no yardstick).
Path following (only for path-following envs, whose records carry
``path_progress`` and ``path_rate``; see :class:`MetricContext`)
    A step *advances* the path parameter when its applied rate is positive
    and the end of the path was not yet reached before it (at the end the
    reference stays put whatever the rate); it *holds* it when the applied
    rate is 0 (the hybrid controller in modes m and p, Remark 3).
    ``rms_tracking_error`` and ``max_tracking_error`` [m]: root mean square
    and maximum of ``||p_e - r(s)||`` over the states reached by advancing
    steps (``nan`` if no step advanced).  ``share_path_held``: share of steps
    with rate 0.  ``time_to_complete`` [s]: first time the path parameter
    reaches the end of the path (``nan`` if never; ``success`` and
    ``time_to_goal`` additionally ask for the end effector within the
    tolerance there).  ``final_path_progress``: ``s / L`` at ``s_T``.
Singularity
    ``max_jpinv``: max ``||J^dagger||`` over all states [1/m].
    ``max_jpinv_task_space``: over the states at either end of a step taken
    under task-space control (hybrid: ``e`` and ``t`` ramping down from
    ``e``; a policy without modes: every step).  ``share_jpinv_above_rho``.
Constraints
    ``min_margin``: min ``d(q, F^c)``.  ``share_margin_below_epsilon``:
    share with ``d < env.epsilon``; ``share_margin_negative``: with ``d < 0``
    (outside ``F``).  ``cost``: sum of ``info["cost"]`` over the steps.
Controls (on the applied input ``u = clip(a, -1, 1) * bound``, the signal
that moves the robot; the path-rate channel of path following is not an
input of the robot and is left out)
    ``max_u_ratio_<c>``: max ``|u_c| / U_c`` for channel ``c`` in ``v``,
    ``omega``, ``q1`` ..; ``max_u_ratio`` the max over channels.
    ``saturation_share``: share of steps where the policy asked for
    ``|a_c| > 1`` in some channel (the env clipped it).
    ``max_du_dt_<c>``: max ``|u_c(k+1) - u_c(k)| / dt`` (a Lipschitz
    estimate, in the channel's unit per second); ``lipschitz``: the same
    normalised by the bound, max over channels [1/s].  ``total_variation``:
    ``sum_k sum_c |u_c(k+1) - u_c(k)| / U_c``.  The jump from rest to
    ``u(0)`` is not counted.
    ``max_action_change``: ``max_k ||a_{k+1} - a_k||_inf`` on the normalised
    actions as the policy returned them (before clipping, every channel, the
    path rate included), the quantity the hybrid controller's rate bound
    limits; 0 for a one-step episode.
Modes (``nan`` for a policy without modes)
    ``time_in_<mode>`` [s] for ``e``, ``m``, ``p``, ``t``; ``intervals_<mode>``
    (separate runs of that mode); ``switches`` (changes of ``sigma``
    between consecutive steps: ``e -> t -> m`` counts 2); ``illegal_switches``
    (changes that are not part of ``e -> t -> m``, ``m -> t -> e``,
    ``m -> t -> p`` or ``p -> t -> m``).  ``max_hold_drift_m`` and
    ``max_hold_drift_p`` [m]: the largest end-effector displacement within
    one interval of ``m`` and of ``p``, from the first state of the interval
    up to the state after its last step
    (:func:`mobman.controllers.convergence.hold_drifts`; equations 15 and 19
    ask for none); ``nan`` also when the mode never occurs.
Compute
    ``us_per_action``: mean CPU time of one ``predict`` call [us]
    (:func:`time.process_time_ns`, so time descheduled does not count).
Bookkeeping
    ``steps``, ``episode_time`` [s], ``truncated``, ``physics_error`` (0/1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from itertools import groupby
from typing import Any

import numpy as np

from mobman.controllers.convergence import hold_drifts
from mobman.envs.robot import check_flag, check_number
from mobman.eval.records import MODES, EpisodeRecord

#: The switching sequences the paper allows: a ``t`` between these pairs.
ALLOWED_TRANSITIONS = frozenset({("e", "m"), ("m", "e"), ("m", "p"), ("p", "m")})


@dataclass(frozen=True)
class MetricContext:
    """What the metrics need to know about the env (not the policy).

    Attributes
    ----------
    dt:
        Control period [s].
    rho:
        Threshold on ``||J^dagger||`` [1/m].
    epsilon:
        Threshold on ``d(q, F^c)``.
    input_bounds:
        ``[U_v, U_omega, U_q1 ..]``, length ``2 + n``.
    success_tolerance:
        Distance under which the set-point counts as reached [m].
    time_limit:
        Episode time limit [s].
    path_following:
        Whether the env is a path-following one (its actions carry the path
        rate as a last channel; its records carry path series).
    """

    dt: float
    rho: float
    epsilon: float
    input_bounds: tuple[float, ...]
    success_tolerance: float
    time_limit: float
    path_following: bool = False

    def __post_init__(self) -> None:
        for name in ("dt", "rho", "success_tolerance", "time_limit"):
            object.__setattr__(self, name, check_number(f"MetricContext.{name}", getattr(self, name)))
        if len(self.input_bounds) < 3:
            raise ValueError(f"MetricContext.input_bounds must be >= 3 positive numbers, got {self.input_bounds!r}")
        bounds = tuple(check_number(f"MetricContext.input_bounds[{i}]", b) for i, b in enumerate(self.input_bounds))
        object.__setattr__(self, "input_bounds", bounds)
        object.__setattr__(self, "path_following", check_flag("MetricContext.path_following", self.path_following))

    @property
    def channels(self) -> tuple[str, ...]:
        """Control channel names ``("v", "omega", "q1", ...)``."""
        return ("v", "omega") + tuple(f"q{i + 1}" for i in range(len(self.input_bounds) - 2))

    @classmethod
    def from_env(cls, env: Any) -> MetricContext:
        """Read the context of a (wrapped) mobman env."""
        base = env.unwrapped
        steps = env.spec.max_episode_steps if env.spec is not None else None
        if steps is None:
            raise ValueError(f"env {env!r} has no max_episode_steps in its spec; the time limit is undefined")
        return cls(
            dt=float(base.dt),
            rho=float(base.rho),
            epsilon=float(base.epsilon),
            input_bounds=tuple(float(b) for b in base.robot.input_bounds),
            success_tolerance=float(base.task.success_tolerance),
            time_limit=float(steps) * float(base.dt),
            path_following=bool(getattr(base, "path_following", False)),
        )


@lru_cache(maxsize=64)
def metric_names(context: MetricContext) -> tuple[str, ...]:
    """Every key :func:`episode_metrics` returns, in report order (kept per context: every episode asks)."""
    names = [
        "success",
        "time_to_goal",
        "final_error",
        "initial_distance",
        "path_ratio",
    ]
    if context.path_following:
        names += list(PATH_METRICS)
    names += [
        "max_jpinv",
        "max_jpinv_task_space",
        "share_jpinv_above_rho",
        "min_margin",
        "share_margin_below_epsilon",
        "share_margin_negative",
        "cost",
        "max_u_ratio",
    ]
    names += [f"max_u_ratio_{c}" for c in context.channels]
    names += ["saturation_share", "lipschitz"]
    names += [f"max_du_dt_{c}" for c in context.channels]
    names += ["total_variation", "max_action_change"]
    names += [f"time_in_{m}" for m in MODES]
    names += [f"intervals_{m}" for m in MODES]
    names += ["switches", "illegal_switches", *HOLD_DRIFT_METRICS]
    names += ["us_per_action", "steps", "episode_time", "truncated", "physics_error"]
    return tuple(names)


#: Metrics of path-following episodes, in report order.
PATH_METRICS = (
    "rms_tracking_error",
    "max_tracking_error",
    "share_path_held",
    "time_to_complete",
    "final_path_progress",
)

#: Largest end-effector drift within one interval of each holding mode, in :data:`~mobman.eval.records.MODES` order.
HOLD_DRIFT_METRICS = ("max_hold_drift_m", "max_hold_drift_p")

#: Metrics that are 0/1 per episode: aggregated as rates with a Wilson interval.
RATE_METRICS = frozenset({"success", "truncated", "physics_error"})

#: Metrics whose lower value is better (used to colour paired differences).
LOWER_IS_BETTER = frozenset(
    {
        "time_to_goal",
        "final_error",
        "path_ratio",
        "rms_tracking_error",
        "max_tracking_error",
        "share_path_held",
        "time_to_complete",
        "max_jpinv",
        "max_jpinv_task_space",
        "share_jpinv_above_rho",
        "share_margin_below_epsilon",
        "share_margin_negative",
        "cost",
        "lipschitz",
        "total_variation",
        "max_action_change",
        "saturation_share",
        "illegal_switches",
        *HOLD_DRIFT_METRICS,
        "us_per_action",
    }
)


def mode_runs(modes: tuple[str | None, ...], transitions: tuple[tuple[str, str] | None, ...]) -> list[tuple]:
    """Run-length encode the mode sequence: ``[(mode, transition, first_step, length), ...]``.

    A ``t`` run is split where its reported ``(from, to)`` changes.
    """
    runs: list[list] = []
    first = 0
    # steps with the same (mode, transition) in a row, then joined where only an ignored transition differs
    for (mode, transition), steps in groupby(zip(modes, transitions)):
        length = len(list(steps))
        key_transition = transition if mode == "t" else None
        if runs and runs[-1][0] == mode and runs[-1][1] == key_transition:
            runs[-1][3] += length
        else:
            runs.append([mode, key_transition, first, length])
        first += length
    return [tuple(run) for run in runs]


def count_illegal_switches(runs: list[tuple]) -> int:
    """Changes of ``sigma`` outside ``e->t->m``, ``m->t->e``, ``m->t->p``, ``p->t->m``.

    A ``t`` run is checked against its reported ``(from, to)`` (or, when the
    policy reports none, against its neighbours): the mode before it must be
    ``from``, the mode after it ``to``, and the pair must be allowed.  A direct
    change between two of ``e``, ``m``, ``p`` is illegal.  A ``t`` run of
    ``(a, b)`` followed at once by a ``t`` run of ``(b, c)`` is legal (``b`` is
    entered and left in the same step, as in ``e -> t -> m -> t -> p`` with no
    time in ``m``); one of ``(a, b)`` followed by ``(c, d)``, ``c != b``, is not.
    """
    illegal = 0
    for i in range(1, len(runs)):
        before, after = runs[i - 1], runs[i]
        a, b = before[0], after[0]
        if a != "t" and b != "t":
            illegal += 1
            continue
        if a == "t" and b == "t":
            # t(a, b) straight into t(b, c): b was entered and left at once (zero dwell)
            first, second = before[1], after[1]
            ok = first is not None and second is not None and first[1] == second[0]
            illegal += 0 if ok and second in ALLOWED_TRANSITIONS else 1
            continue
        if b == "t":
            transition = after[1]
            if transition is None:
                following = runs[i + 1][0] if i + 1 < len(runs) else None
                ok = following is None or (a, following) in ALLOWED_TRANSITIONS
            else:
                ok = transition in ALLOWED_TRANSITIONS and transition[0] == a
            illegal += 0 if ok else 1
        else:
            transition = before[1]
            if transition is None:
                preceding = runs[i - 2][0] if i >= 2 else None
                ok = preceding is None or (preceding, b) in ALLOWED_TRANSITIONS
            else:
                ok = transition[1] == b
            illegal += 0 if ok else 1
    return illegal


def path_metrics(record: EpisodeRecord) -> dict[str, float]:
    """The path-following metrics of one episode (definitions in the module docstring).

    Raises
    ------
    ValueError
        If the record carries no path-following series.
    """
    path_rate, progress = record.path_rate, record.path_progress
    if path_rate is None or progress is None:  # not record.path_following
        raise ValueError("the record carries no path_progress / path_rate series")
    nan = math.nan
    error = record.distance[1:]  # ||p_e - r(s)|| at s_1 .. s_T, (T,)
    rate = path_rate[1:]  # rate applied over step k - 1 -> k, (T,)
    advancing = (rate > 0.0) & (progress[:-1] < 1.0)
    ended = np.flatnonzero(progress >= 1.0)
    return {
        "rms_tracking_error": float(np.sqrt(np.mean(error[advancing] ** 2))) if advancing.any() else nan,
        "max_tracking_error": float(np.max(error[advancing])) if advancing.any() else nan,
        "share_path_held": float(np.mean(rate == 0.0)) if rate.size else nan,
        "time_to_complete": float(record.time[ended[0]]) if ended.size else nan,
        "final_path_progress": float(progress[-1]),
    }


def episode_metrics(record: EpisodeRecord, context: MetricContext) -> dict[str, float]:
    """All metrics of one episode (see the module docstring for definitions and units).

    Parameters
    ----------
    record:
        The episode's states, actions and modes.
    context:
        The env's thresholds, bounds and time step.

    Returns
    -------
    dict
        ``{name: float}`` with the keys of :func:`metric_names`; 0/1 for the
        rate metrics, ``nan`` where undefined.
    """
    nan = math.nan
    dt = context.dt
    time = record.time
    distance = record.distance
    steps = record.steps
    channels = context.channels
    if record.path_following != context.path_following:
        kind = "carries" if record.path_following else "carries no"
        raise ValueError(
            f"the record {kind} path-following series but the context has path_following={context.path_following}"
        )
    expected = len(channels) + (1 if context.path_following else 0)
    if record.actions.size and record.actions.shape[1] != expected:
        raise ValueError(
            f"actions have {record.actions.shape[1]} channels but the context expects {expected} "
            f"({len(channels)} input bounds{' and the path rate' if context.path_following else ''})"
        )
    out: dict[str, float] = {}

    # task
    within = record.is_success & (time <= context.time_limit + 1e-9)
    reached = np.flatnonzero(within)
    out["success"] = 1.0 if reached.size else 0.0
    out["time_to_goal"] = float(time[reached[0]]) if reached.size else nan
    out["final_error"] = float(distance[-1])
    out["initial_distance"] = float(distance[0])
    path = float(np.sum(np.hypot(*np.diff(record.ee_pos, axis=0).T))) if steps else 0.0
    progress = float(distance[0] - distance[-1])
    out["path_ratio"] = path / progress if progress > 0.0 and not context.path_following else nan
    if context.path_following:
        out.update(path_metrics(record))

    # singularity
    jpinv = record.jpinv_norm
    after = slice(1, None)
    out["max_jpinv"] = float(np.max(jpinv))
    task_states = np.zeros(steps + 1, dtype=bool)
    task_states[:-1] |= record.task_space
    task_states[1:] |= record.task_space
    out["max_jpinv_task_space"] = float(np.max(jpinv[task_states])) if task_states.any() else nan
    out["share_jpinv_above_rho"] = float(np.mean(jpinv[after] > context.rho)) if steps else 0.0

    # constraints
    margin = record.joint_margin
    out["min_margin"] = float(np.min(margin))
    out["share_margin_below_epsilon"] = float(np.mean(margin[after] < context.epsilon)) if steps else 0.0
    out["share_margin_negative"] = float(np.mean(margin[after] < 0.0)) if steps else 0.0
    out["cost"] = float(np.sum(record.cost[after]))

    # controls
    bounds = np.asarray(context.input_bounds)
    if steps:
        requested = record.actions[:, : len(channels)]  # (T, 2 + n), normalised; path rate dropped
        ratio = np.clip(np.abs(requested), 0.0, 1.0)  # |u| / U of the applied input
        max_ratio = ratio.max(axis=0)
        out["max_u_ratio"] = float(max_ratio.max())
        for c, value in zip(channels, max_ratio):
            out[f"max_u_ratio_{c}"] = float(value)
        out["saturation_share"] = float(np.mean(np.any(np.abs(requested) > 1.0, axis=1)))
        applied = np.clip(requested, -1.0, 1.0)  # normalised u / U
        if steps > 1:
            jumps = np.abs(np.diff(applied, axis=0))  # (T - 1, 2 + n), in units of the bound
            rate = jumps.max(axis=0) / dt
            out["lipschitz"] = float(rate.max())
            for c, value, bound in zip(channels, rate, bounds):
                out[f"max_du_dt_{c}"] = float(value * bound)
            out["total_variation"] = float(jumps.sum())
            out["max_action_change"] = float(np.max(np.abs(np.diff(record.actions, axis=0))))
        else:
            out["lipschitz"] = 0.0
            for c in channels:
                out[f"max_du_dt_{c}"] = 0.0
            out["total_variation"] = 0.0
            out["max_action_change"] = 0.0
    else:
        for key in ("max_u_ratio", "saturation_share", "lipschitz", "total_variation", "max_action_change"):
            out[key] = nan
        for c in channels:
            out[f"max_u_ratio_{c}"] = nan
            out[f"max_du_dt_{c}"] = nan

    # modes
    modal = any(mode is not None for mode in record.modes)
    if modal:
        runs = mode_runs(record.modes, record.transitions)
        for mode in MODES:
            out[f"time_in_{mode}"] = sum(run[3] for run in runs if run[0] == mode) * dt
            out[f"intervals_{mode}"] = float(sum(1 for run in runs if run[0] == mode))
        out["switches"] = float(len(runs) - 1)
        out["illegal_switches"] = float(count_illegal_switches(runs))
        drifts = hold_drifts(record.modes, record.ee_pos)  # {"m": .., "p": ..} [m]; 0 for a mode never visited
        for name in HOLD_DRIFT_METRICS:
            mode = name.rsplit("_", 1)[1]
            out[name] = drifts[mode] if mode in record.modes else nan
    else:
        for mode in MODES:
            out[f"time_in_{mode}"] = nan
            out[f"intervals_{mode}"] = nan
        out["switches"] = nan
        out["illegal_switches"] = nan
        for name in HOLD_DRIFT_METRICS:
            out[name] = nan

    # compute and bookkeeping
    out["us_per_action"] = float(np.mean(record.compute_ns)) / 1000.0 if steps else nan
    out["steps"] = float(steps)
    out["episode_time"] = float(time[-1] - time[0])
    out["truncated"] = 1.0 if record.truncated else 0.0
    out["physics_error"] = 1.0 if record.physics_error is not None else 0.0
    return {name: out[name] for name in metric_names(context)}
