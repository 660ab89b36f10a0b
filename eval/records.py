"""Per-step records of one episode, built from the env's ``info`` and the policy's reported mode.

An episode of ``T`` steps has ``T + 1`` states ``s_0 .. s_T`` (``s_0`` from
the ``info`` of ``reset``, ``s_k`` from the ``info`` of step ``k``) and ``T``
actions ``a_0 .. a_{T-1}``; action ``a_k`` was chosen at ``s_k`` in mode
``sigma_k`` and held over ``[t_k, t_{k+1})``.

:class:`EpisodeRecorder` appends Python floats to lists while the episode
runs (a few hundred nanoseconds a step) and turns them into numpy arrays once,
in :meth:`EpisodeRecorder.finish`.  Nothing here knows which policy acted: a
policy without modes reports ``mode = None`` and ``task_space = True``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: The hybrid controller's modes, in the order used for plots and tables.
MODES = ("e", "m", "p", "t")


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
        Wall time of each ``predict`` call, shape ``(T,)`` [ns].
    terminated, truncated:
        How the episode ended.
    physics_error:
        The backend's error message if it blew up, else ``None``.
    base_pose, q:
        Only when recorded with ``trace=True``: shapes ``(T + 1, 3)`` and
        ``(T + 1, n)``; else ``None``.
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

    @property
    def steps(self) -> int:
        """Number of actions ``T``."""
        return int(self.actions.shape[0])

    def trace(self) -> dict[str, Any]:
        """JSON-ready per-step trace (needs ``trace=True`` at recording) for plots."""
        if self.base_pose is None or self.q is None:
            raise ValueError("this record holds no trace; record it with EpisodeRecorder(trace=True)")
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


@dataclass
class EpisodeRecorder:
    """Collects the per-step record of one episode.

    Parameters
    ----------
    trace:
        Also keep the platform pose and ``q`` of every state (for plots).
    """

    trace: bool = False
    _time: list[float] = field(default_factory=list)
    _ee_x: list[float] = field(default_factory=list)
    _ee_y: list[float] = field(default_factory=list)
    _distance: list[float] = field(default_factory=list)
    _jpinv: list[float] = field(default_factory=list)
    _margin: list[float] = field(default_factory=list)
    _cost: list[float] = field(default_factory=list)
    _success: list[bool] = field(default_factory=list)
    _actions: list[list[float]] = field(default_factory=list)
    _modes: list[str | None] = field(default_factory=list)
    _task_space: list[bool] = field(default_factory=list)
    _transitions: list[tuple[str, str] | None] = field(default_factory=list)
    _compute_ns: list[int] = field(default_factory=list)
    _base_pose: list[list[float]] = field(default_factory=list)
    _q: list[list[float]] = field(default_factory=list)
    _physics_error: str | None = None

    def observe(self, info: Mapping[str, Any]) -> None:
        """Record state ``s_k`` from an ``info`` dict of ``reset`` or ``step``."""
        ee = info["ee_pos"]
        self._time.append(info["time"])
        self._ee_x.append(float(ee[0]))
        self._ee_y.append(float(ee[1]))
        self._distance.append(info["distance"])
        self._jpinv.append(info["jpinv_norm"])
        self._margin.append(info["joint_margin"])
        self._cost.append(info["cost"])
        self._success.append(info["is_success"])
        if self.trace:
            self._base_pose.append([float(v) for v in info["base_pose"]])
            self._q.append([float(v) for v in info["q"]])
        error = info.get("physics_error")
        if error is not None:
            self._physics_error = str(error)

    def act(self, action: Any, description: Mapping[str, Any] | None, compute_ns: int) -> None:
        """Record action ``a_k``, the mode the policy reported for it and the time ``predict`` took [ns].

        ``description`` is one entry of ``policy.describe(state)``; ``None``
        for a policy that reports no mode (then the action counts as
        task-space control).
        """
        self._actions.append(np.asarray(action, dtype=float).reshape(-1).tolist())
        self._compute_ns.append(compute_ns)
        if description is None:
            self._modes.append(None)
            self._task_space.append(True)
            self._transitions.append(None)
            return
        mode = description.get("mode")
        if mode is not None and mode not in MODES:
            raise ValueError(f"policy reported mode {mode!r}; expected one of {MODES} or None")
        self._modes.append(mode)
        self._task_space.append(bool(description.get("task_space", True)))
        transition = description.get("transition")
        self._transitions.append(None if transition is None else (str(transition[0]), str(transition[1])))

    def finish(self, terminated: bool, truncated: bool) -> EpisodeRecord:
        """Freeze the lists into an :class:`EpisodeRecord`."""
        if len(self._time) != len(self._actions) + 1:
            raise ValueError(
                f"an episode needs one more state than actions, got {len(self._time)} states "
                f"and {len(self._actions)} actions"
            )
        width = len(self._actions[0]) if self._actions else 0
        return EpisodeRecord(
            time=np.asarray(self._time, dtype=float),
            ee_pos=np.column_stack((self._ee_x, self._ee_y)),
            distance=np.asarray(self._distance, dtype=float),
            jpinv_norm=np.asarray(self._jpinv, dtype=float),
            joint_margin=np.asarray(self._margin, dtype=float),
            cost=np.asarray(self._cost, dtype=float),
            is_success=np.asarray(self._success, dtype=bool),
            actions=np.asarray(self._actions, dtype=float).reshape(len(self._actions), width),
            modes=tuple(self._modes),
            task_space=np.asarray(self._task_space, dtype=bool),
            transitions=tuple(self._transitions),
            compute_ns=np.asarray(self._compute_ns, dtype=float),
            terminated=bool(terminated),
            truncated=bool(truncated),
            physics_error=self._physics_error,
            base_pose=np.asarray(self._base_pose, dtype=float) if self.trace else None,
            q=np.asarray(self._q, dtype=float) if self.trace else None,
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
) -> EpisodeRecord:
    """Build an :class:`EpisodeRecord` directly from sequences (for analysis of logged data).

    Missing per-state series default to zeros / ``inf`` margin; missing modes
    to a policy without modes.
    """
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
        is_success=distance_array < success_tolerance,
        actions=np.asarray(actions, dtype=float).reshape(steps, -1) if steps else np.zeros((0, 0)),
        modes=tuple(modes) if modes is not None else (None,) * steps,
        task_space=np.ones(steps, dtype=bool) if task_space is None else np.asarray(task_space, dtype=bool),
        transitions=tuple(transitions) if transitions is not None else (None,) * steps,
        compute_ns=np.zeros(steps) if compute_ns is None else np.asarray(compute_ns, dtype=float),
    )
