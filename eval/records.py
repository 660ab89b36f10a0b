"""Per-step records of one episode, built from the env's ``info`` and the policy's reported mode.

An episode of ``T`` steps has ``T + 1`` states ``s_0 .. s_T`` (``s_0`` from
the ``info`` of ``reset``, ``s_k`` from the ``info`` of step ``k``) and ``T``
actions ``a_0 .. a_{T-1}``; action ``a_k`` was chosen at ``s_k`` in mode
``sigma_k`` and held over ``[t_k, t_{k+1})``.

:class:`EpisodeRecorder` pulls the scalars it needs out of each ``info`` into
one tuple per state as the episode runs, keeps the small arrays
(``ee_pos``; ``base_pose`` and ``q`` when tracing) by reference instead of
copying them, and builds the numpy arrays once, in
:meth:`EpisodeRecorder.finish`.  The ``info`` dicts themselves are not kept.
Path-following envs (an ``info`` with ``path_rate``) add ``path_progress``
and ``path_rate`` per state.  Nothing here knows which policy acted: a policy
without modes reports ``mode = None`` and ``task_space = True``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: The hybrid controller's modes, in the order used for plots and tables.
MODES = ("e", "m", "p", "t")
_MODE_SET = frozenset(MODES)


@dataclass(frozen=True)
class EpisodeRecord:
    """The arrays of one finished episode.

    Attributes
    ----------
    time:
        ``t_k`` of the states, shape ``(T + 1,)`` [s].
    ee_pos:
        End effector ``p_e``, shape ``(T + 1, 2)`` [m].
    distance:
        ``||p_e - p*||``, shape ``(T + 1,)`` [m].
    jpinv_norm:
        ``||J^dagger||``, shape ``(T + 1,)`` [1/m].
    joint_margin:
        ``d(q, F^c)``, signed, shape ``(T + 1,)`` [rad or m].
    cost:
        The env's per-state cost indicator, shape ``(T + 1,)``.
    is_success:
        Within the success tolerance, shape ``(T + 1,)``.
    actions:
        Normalised actions as the policy returned them, shape ``(T, 2 + n)``.
    modes:
        ``sigma_k`` (``"e"``, ``"m"``, ``"p"``, ``"t"`` or ``None``), length ``T``.
    task_space:
        Whether ``a_k`` applied task-space control, shape ``(T,)``.
    transitions:
        ``(from, to)`` while ``sigma_k = "t"``, else ``None``; length ``T``.
    compute_ns:
        CPU time of each ``predict`` call (the episode loop measures it with
        :func:`time.process_time_ns`), shape ``(T,)`` [ns].
    terminated, truncated:
        How the episode ended.
    physics_error:
        The backend's error message if it blew up, else ``None``.
    base_pose, q:
        Only when recorded with ``trace=True``: shapes ``(T + 1, 3)`` and
        ``(T + 1, n)``; else ``None``.
    path_progress:
        Path following only: ``s / L`` at each state, shape ``(T + 1,)``
        (``info["path_progress"]``); ``None`` for other tasks.
    path_rate:
        Path following only: the applied path rate in ``[0, 1]`` reported
        with each state, shape ``(T + 1,)``; entry ``k >= 1`` is the rate of
        step ``k - 1`` (``0``: the path parameter was held over that step),
        entry 0 (reset) is 0.  ``distance`` is then the tracking error
        ``||p_e - r(s)||``.
    path:
        Path following with ``trace=True``: the placed path polyline of the
        episode, shape ``(m, 2)`` [m]; else ``None``.
    """

    time: np.ndarray
    ee_pos: np.ndarray
    distance: np.ndarray
    jpinv_norm: np.ndarray
    joint_margin: np.ndarray
    cost: np.ndarray
    is_success: np.ndarray
    actions: np.ndarray
    modes: tuple[str | None, ...]
    task_space: np.ndarray
    transitions: tuple[tuple[str, str] | None, ...]
    compute_ns: np.ndarray
    terminated: bool = False
    truncated: bool = False
    physics_error: str | None = None
    base_pose: np.ndarray | None = None
    q: np.ndarray | None = None
    path_progress: np.ndarray | None = None
    path_rate: np.ndarray | None = None
    path: np.ndarray | None = None

    @property
    def steps(self) -> int:
        """Number of actions ``T``."""
        return int(self.actions.shape[0])

    @property
    def path_following(self) -> bool:
        """Whether the record carries path-following series (``path_progress`` and ``path_rate``)."""
        return self.path_rate is not None and self.path_progress is not None

    def trace(self) -> dict[str, Any]:
        """JSON-ready per-step trace (needs ``trace=True`` at recording) for plots."""
        if self.base_pose is None or self.q is None:
            raise ValueError("this record holds no trace; record it with EpisodeRecorder(trace=True)")
        path = {}
        if self.path_following:
            path = {"path_progress": self.path_progress.tolist(), "path_rate": self.path_rate.tolist()}
            if self.path is not None:
                path["path"] = self.path.tolist()
        return {
            "time": self.time.tolist(),
            "base_pose": self.base_pose.tolist(),
            "q": self.q.tolist(),
            "ee_pos": self.ee_pos.tolist(),
            "distance": self.distance.tolist(),
            "jpinv_norm": [_json_float(v) for v in self.jpinv_norm.tolist()],
            "joint_margin": self.joint_margin.tolist(),
            "actions": self.actions.tolist(),
            "modes": list(self.modes),
            "task_space": self.task_space.tolist(),
            "transitions": [None if t is None else list(t) for t in self.transitions],
            **path,
        }


def _json_float(value: float) -> float | str:
    return value if np.isfinite(value) else str(value)


def trace_arrays(trace: Mapping[str, Any]) -> dict[str, Any]:
    """Inverse of :meth:`EpisodeRecord.trace`: lists back to arrays (``"inf"`` back to ``inf``)."""
    out: dict[str, Any] = {}
    for key, value in trace.items():
        if key in ("modes",):
            out[key] = tuple(value)
        elif key == "transitions":
            out[key] = tuple(None if t is None else tuple(t) for t in value)
        elif key == "task_space":
            out[key] = np.asarray(value, dtype=bool)
        else:
            out[key] = np.asarray([float(v) if isinstance(v, str) else v for v in value], dtype=float)
    return out


class EpisodeRecorder:
    """Collects the per-step record of one episode.

    Per state, :meth:`observe` stores one tuple of the scalars the metrics
    need and a reference to ``info["ee_pos"]`` (the env returns fresh arrays
    every step, so no copy is needed); per action, :meth:`act` stores the
    action, the mode report and the ``predict`` time.  :meth:`finish` turns
    the lists into arrays in one pass each.

    Parameters
    ----------
    trace:
        Also keep the platform pose and ``q`` of every state (for plots).
    path:
        The placed path polyline of the episode, shape ``(m, 2)`` [m], stored
        in the record when tracing a path-following episode.
    """

    __slots__ = (
        "trace",
        "path",
        "_rows",
        "_path_rows",
        "_ee",
        "_poses",
        "_qs",
        "_last",
        "_actions",
        "_descriptions",
        "_compute_ns",
    )

    def __init__(self, trace: bool = False, path: Any = None) -> None:
        self.trace = bool(trace)
        self.path = path
        self._rows: list[tuple] = []
        self._path_rows: list[tuple[float, float]] | None = None
        self._ee: list[Any] = []
        self._poses: list[Any] = []
        self._qs: list[Any] = []
        self._last: Mapping[str, Any] | None = None
        self._actions: list[Any] = []
        self._descriptions: list[Mapping[str, Any] | None] = []
        self._compute_ns: list[int] = []

    def observe(self, info: Mapping[str, Any]) -> None:
        """Record state ``s_k`` from an ``info`` dict of ``reset`` or ``step``."""
        self._rows.append(
            (info["time"], info["distance"], info["jpinv_norm"], info["joint_margin"], info["cost"], info["is_success"])
        )
        self._ee.append(info["ee_pos"])
        path_rows = self._path_rows
        if path_rows is None and self._last is None and "path_rate" in info:
            path_rows = self._path_rows = []
        if path_rows is not None:
            path_rows.append((info["path_progress"], info["path_rate"]))
        if self.trace:
            self._poses.append(info["base_pose"])
            self._qs.append(info["q"])
        self._last = info

    def act(self, action: Any, description: Mapping[str, Any] | None, compute_ns: int) -> None:
        """Record action ``a_k``, the mode the policy reported for it and the CPU time ``predict`` took [ns].

        ``description`` is one entry of ``policy.describe(state)``; ``None``
        for a policy that reports no mode (then the action counts as
        task-space control).
        """
        self._actions.append(action)
        self._descriptions.append(description)
        self._compute_ns.append(compute_ns)

    def finish(self, terminated: bool, truncated: bool) -> EpisodeRecord:
        """Build the :class:`EpisodeRecord` from the recorded lists.

        A physics error is read from the last state's ``info`` (the env
        truncates the episode at the step that reports it).

        Raises
        ------
        ValueError
            If the states are not one more than the actions, a path-following
            state lacks its path fields, or a reported mode is not one of
            :data:`MODES` or ``None``.
        """
        rows, descriptions = self._rows, self._descriptions
        states, steps = len(rows), len(self._actions)
        if states != steps + 1:
            raise ValueError(f"an episode needs one more state than actions, got {states} states and {steps} actions")
        if self._path_rows is not None and len(self._path_rows) != states:
            raise ValueError("path following: every state's info needs path_progress and path_rate")
        columns = np.array(rows, dtype=float).reshape(states, 6)  # (T + 1, 6)
        actions = np.asarray(self._actions, dtype=float).reshape(steps, -1) if steps else np.zeros((0, 0))
        modes = tuple(None if d is None else d.get("mode") for d in descriptions)
        unknown = set(modes) - _MODE_SET - {None}
        if unknown:
            raise ValueError(f"policy reported modes {sorted(unknown)}; expected one of {MODES} or None")
        error = self._last.get("physics_error") if self._last is not None else None
        path_columns = np.array(self._path_rows, dtype=float) if self._path_rows is not None else None
        return EpisodeRecord(
            time=columns[:, 0],
            ee_pos=np.array(self._ee, dtype=float).reshape(states, 2),
            distance=columns[:, 1],
            jpinv_norm=columns[:, 2],
            joint_margin=columns[:, 3],
            cost=columns[:, 4],
            is_success=columns[:, 5] > 0.5,
            actions=actions,  # (T, 2 + n), or (T, 3 + n) with the path rate
            modes=modes,
            task_space=np.array(
                [True if d is None else bool(d.get("task_space", True)) for d in descriptions], dtype=bool
            ),
            transitions=tuple(
                None if d is None or d.get("transition") is None else (str(d["transition"][0]), str(d["transition"][1]))
                for d in descriptions
            ),
            compute_ns=np.array(self._compute_ns, dtype=float),
            terminated=bool(terminated),
            truncated=bool(truncated),
            physics_error=None if error is None else str(error),
            base_pose=np.array(self._poses, dtype=float) if self.trace else None,
            q=np.array(self._qs, dtype=float).reshape(states, -1) if self.trace else None,
            path_progress=None if path_columns is None else path_columns[:, 0],
            path_rate=None if path_columns is None else path_columns[:, 1],
            path=None
            if path_columns is None or self.path is None or not self.trace
            else np.array(self.path, dtype=float).reshape(-1, 2),
        )


def records_from_sequences(
    distance: Sequence[float],
    ee_pos: Sequence[Sequence[float]],
    actions: Sequence[Sequence[float]],
    dt: float,
    jpinv_norm: Sequence[float] | None = None,
    joint_margin: Sequence[float] | None = None,
    cost: Sequence[float] | None = None,
    success_tolerance: float = 0.05,
    modes: Sequence[str | None] | None = None,
    task_space: Sequence[bool] | None = None,
    transitions: Sequence[tuple[str, str] | None] | None = None,
    compute_ns: Sequence[float] | None = None,
    path_progress: Sequence[float] | None = None,
    path_rate: Sequence[float] | None = None,
    is_success: Sequence[bool] | None = None,
) -> EpisodeRecord:
    """Build an :class:`EpisodeRecord` directly from sequences (for analysis of logged data).

    Missing per-state series default to zeros / ``inf`` margin; missing modes
    to a policy without modes.  ``is_success`` defaults to
    ``distance < success_tolerance`` (for path following, pass the env's
    flag: the end of the path reached within the tolerance).  Pass
    ``path_progress`` and ``path_rate`` (both, one entry per state) for a
    path-following episode.
    """
    if (path_progress is None) != (path_rate is None):
        raise ValueError("pass both path_progress and path_rate, or neither")
    states = len(distance)
    steps = len(actions)
    if states != steps + 1:
        raise ValueError(f"need len(distance) == len(actions) + 1, got {states} and {steps}")
    distance_array = np.asarray(distance, dtype=float)
    return EpisodeRecord(
        time=np.arange(states) * float(dt),
        ee_pos=np.asarray(ee_pos, dtype=float).reshape(states, 2),
        distance=distance_array,
        jpinv_norm=np.zeros(states) if jpinv_norm is None else np.asarray(jpinv_norm, dtype=float),
        joint_margin=np.full(states, np.inf) if joint_margin is None else np.asarray(joint_margin, dtype=float),
        cost=np.zeros(states) if cost is None else np.asarray(cost, dtype=float),
        is_success=distance_array < success_tolerance if is_success is None else np.asarray(is_success, dtype=bool),
        actions=np.asarray(actions, dtype=float).reshape(steps, -1) if steps else np.zeros((0, 0)),
        modes=tuple(modes) if modes is not None else (None,) * steps,
        task_space=np.ones(steps, dtype=bool) if task_space is None else np.asarray(task_space, dtype=bool),
        transitions=tuple(transitions) if transitions is not None else (None,) * steps,
        compute_ns=np.zeros(steps) if compute_ns is None else np.asarray(compute_ns, dtype=float),
        path_progress=None if path_progress is None else _series("path_progress", path_progress, states),
        path_rate=None if path_rate is None else _series("path_rate", path_rate, states),
    )


def _series(name: str, values: Sequence[float], states: int) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.shape != (states,):
        raise ValueError(f"{name} needs one entry per state ({states}), got shape {array.shape}")
    return array
