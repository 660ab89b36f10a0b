"""Episode records built from plain sequences: the metrics' tests state an episode directly."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mobman.eval.records import EpisodeRecord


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
    """An :class:`~mobman.eval.records.EpisodeRecord` built directly from sequences, for the metrics' tests.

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
