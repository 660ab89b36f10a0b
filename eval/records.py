"""Per-step records of one episode, built from the env's ``info`` and the policy's reported mode.

An episode of ``T`` steps has ``T + 1`` states ``s_0 .. s_T`` (``s_0`` from
the ``info`` of ``reset``, ``s_k`` from the ``info`` of step ``k``) and ``T``
actions ``a_0 .. a_{T-1}``; action ``a_k`` was chosen at ``s_k`` in mode
``sigma_k`` and held over ``[t_k, t_{k+1})``.

:class:`EpisodeRecorder` keeps references while the episode runs (three
list appends a step: the env's ``info``, the action, the mode report) and
turns them into numpy arrays once, in :meth:`EpisodeRecorder.finish`.  The env
returns a fresh ``info`` dict every step, so keeping it is safe.  Nothing here knows which policy acted: a
policy without modes reports ``mode = None`` and ``task_space = True``.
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


class EpisodeRecorder:
    """Collects the per-step record of one episode.

    The loop only keeps references (the ``info`` dict of each state, the
    action array and the mode report of each step: three list appends); the
    floats are pulled out in one pass by :meth:`finish`, which is cheaper than
    converting them step by step.

    Parameters
    ----------
    trace:
        Also keep the platform pose and ``q`` of every state (for plots).
    """

    __slots__ = ("trace", "_infos", "_actions", "_descriptions", "_compute_ns")

    def __init__(self, trace: bool = False) -> None:
        self.trace = bool(trace)
        self._infos: list[Mapping[str, Any]] = []
        self._actions: list[Any] = []
        self._descriptions: list[Mapping[str, Any] | None] = []
        self._compute_ns: list[int] = []

    def observe(self, info: Mapping[str, Any]) -> None:
        """Record state ``s_k`` from an ``info`` dict of ``reset`` or ``step`` (kept by reference, not copied)."""
        self._infos.append(info)

    def act(self, action: Any, description: Mapping[str, Any] | None, compute_ns: int) -> None:
        """Record action ``a_k``, the mode the policy reported for it and the time ``predict`` took [ns].

        ``description`` is one entry of ``policy.describe(state)``; ``None``
        for a policy that reports no mode (then the action counts as
        task-space control).
        """
        self._actions.append(action)
        self._descriptions.append(description)
        self._compute_ns.append(compute_ns)

    def finish(self, terminated: bool, truncated: bool) -> EpisodeRecord:
        """Pull the arrays out of the kept references into an :class:`EpisodeRecord`.

        Raises
        ------
        ValueError
            If the states are not one more than the actions, or a reported
            mode is not one of :data:`MODES` or ``None``.
        """
        infos, descriptions = self._infos, self._descriptions
        if len(infos) != len(self._actions) + 1:
            raise ValueError(
                f"an episode needs one more state than actions, got {len(infos)} states "
                f"and {len(self._actions)} actions"
            )
        steps = len(self._actions)
        actions = np.array([np.asarray(a, dtype=float).reshape(-1) for a in self._actions]) if steps else None
        modes = tuple(None if d is None else d.get("mode") for d in descriptions)
        unknown = set(modes) - _MODE_SET - {None}
        if unknown:
            raise ValueError(f"policy reported modes {sorted(unknown)}; expected one of {MODES} or None")
        errors = [i.get("physics_error") for i in infos if i.get("physics_error") is not None]
        return EpisodeRecord(
            time=np.array([i["time"] for i in infos], dtype=float),
            ee_pos=np.array([i["ee_pos"] for i in infos], dtype=float).reshape(len(infos), 2),
            distance=np.array([i["distance"] for i in infos], dtype=float),
            jpinv_norm=np.array([i["jpinv_norm"] for i in infos], dtype=float),
            joint_margin=np.array([i["joint_margin"] for i in infos], dtype=float),
            cost=np.array([i["cost"] for i in infos], dtype=float),
            is_success=np.array([i["is_success"] for i in infos], dtype=bool),
            actions=actions if actions is not None else np.zeros((0, 0)),  # (T, 2 + n)
            modes=modes,
            task_space=np.array([True if d is None else bool(d.get("task_space", True)) for d in descriptions],
                                dtype=bool),
            transitions=tuple(
                None if d is None or d.get("transition") is None else (str(d["transition"][0]), str(d["transition"][1]))
                for d in descriptions
            ),
            compute_ns=np.array(self._compute_ns, dtype=float),
            terminated=bool(terminated),
            truncated=bool(truncated),
            physics_error=str(errors[-1]) if errors else None,
            base_pose=np.array([i["base_pose"] for i in infos], dtype=float) if self.trace else None,
            q=np.array([i["q"] for i in infos], dtype=float) if self.trace else None,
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
