"""Per-step records of episodes, built from the env's ``info`` and the policy's reported mode.

An episode of ``T`` steps has ``T + 1`` states ``s_0 .. s_T`` (``s_0`` from
the ``info`` of ``reset``, ``s_k`` from the ``info`` of step ``k``) and ``T``
actions ``a_0 .. a_{T-1}``; action ``a_k`` was chosen at ``s_k`` in mode
``sigma_k`` and held over ``[t_k, t_{k+1})``.

:class:`BatchRecorder` keeps the episodes running in the rows of a batch
column-wise: per state it writes the entries it needs of a batched ``info``
(:data:`STATE_KEYS`, ``ee_pos``; ``base_pose`` and ``q`` when tracing) into
per-state columns at each row's own step, one array operation per entry for
all rows, and it builds each episode's :class:`EpisodeRecord` once, when the
episode ends.  :class:`EpisodeRecorder` is that recorder with one row, fed by
a single env's ``info``: one episode at a time and a batch build their records
with the same code.  The ``info`` dicts themselves are not kept.
Path-following envs (an ``info`` with ``path_rate``) add ``path_progress``
and ``path_rate`` per state.  Nothing here knows which policy acted: a policy
without modes reports ``mode = None`` and ``task_space = True``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mobman.controllers.base import ModeCodes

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
        if self.path_progress is not None and self.path_rate is not None:  # path_following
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


#: Scalars of every state's ``info`` that the records keep, besides ``ee_pos``.
STATE_KEYS = ("time", "distance", "jpinv_norm", "joint_margin", "cost", "is_success")
#: Path-following entries of every state's ``info``, kept when the first state's ``info`` has ``path_rate``.
PATH_KEYS = ("path_progress", "path_rate")
#: Entries kept only when tracing.
TRACE_KEYS = ("base_pose", "q")


#: The mode report of an action of a policy without modes: no mode, task-space control, no transition.
NO_MODE: tuple[Any, bool, tuple[str, str] | None] = (None, True, None)


def mode_report(description: Mapping[str, Any] | None) -> tuple[Any, bool, tuple[str, str] | None]:
    """``(mode, task_space, transition)`` of one entry of ``policy.describe(state)``.

    ``None`` (a policy that reports no mode) is :data:`NO_MODE`; a missing
    ``task_space`` counts as task-space control, a missing ``transition`` as
    none.
    """
    if description is None:
        return NO_MODE
    transition = description.get("transition")
    return (
        description.get("mode"),
        bool(description.get("task_space", True)),
        None if transition is None else (str(transition[0]), str(transition[1])),
    )


class _ReportCodes(dict):
    """Codes of mode reports, ``0, 1, ..`` in the order first seen, looked up by a description's raw entries.

    A key is ``None`` (no description) or a description's ``(mode,
    task_space, transition)`` as it gave them; a key not seen before gets
    the code of its :func:`mode_report`, a new report the next code.
    :attr:`reports` lists the reports in code order.
    """

    def __init__(self) -> None:
        super().__init__()
        self._codes: dict[tuple[Any, bool, tuple[str, str] | None], int] = {}
        self._last_table: tuple[Sequence, np.ndarray] | None = None

    def __missing__(self, key: tuple | None) -> int:
        description = None if key is None else dict(zip(("mode", "task_space", "transition"), key))
        code = self[key] = self.code(mode_report(description))
        return code

    def code(self, report: tuple[Any, bool, tuple[str, str] | None]) -> int:
        """The code of ``report``."""
        return self._codes.setdefault(report, len(self._codes))

    def of(self, descriptions: Sequence[Mapping[str, Any] | None]) -> list[int]:
        """The code of each description's report."""
        try:
            # one lookup per description, no call: a batch has a description per row and step
            return [
                self[None if d is None else (d.get("mode"), d.get("task_space", True), d.get("transition"))]
                for d in descriptions
            ]
        except TypeError:  # an unhashable entry (a transition given as a list): through mode_report
            return [self.code(mode_report(d)) for d in descriptions]

    def of_table(self, reports: Sequence[Mapping[str, Any] | None]) -> np.ndarray:
        """The code of each entry of a table of descriptions, as an array (the last table's is kept)."""
        last = self._last_table
        if last is not None and last[0] is reports:
            return last[1]
        codes = np.array(self.of(reports), dtype=np.intp)
        self._last_table = (reports, codes)
        return codes

    @property
    def reports(self) -> list[tuple[Any, bool, tuple[str, str] | None]]:
        return list(self._codes)


class BatchRecorder:
    """Collects the per-step records of the episodes running in the rows of a batch, column by column.

    Row ``r`` holds one episode at a time.  Per state, :meth:`observe_rows`
    writes the recorded entries of a batched ``info`` (arrays with a leading
    axis of ``num_rows``) into per-state columns at each row's own step;
    per action, :meth:`act_rows` writes the actions, the ``predict`` time and
    the code of each row's :func:`mode_report` (no description outlives its
    step).  :meth:`finish_row` cuts one row's episode out of
    the columns as an :class:`EpisodeRecord` and empties the row for its next
    episode.  No per-row ``info`` dict is built and nothing is copied per row
    and step; the columns double in length when an episode outgrows them.

    :class:`EpisodeRecorder` is the same recorder with one row, fed by a
    single env, so that both build their records with the same code.

    Parameters
    ----------
    num_rows:
        Rows of the batch (>= 1).
    trace:
        Also keep the platform pose and ``q`` of every state (for plots).
    capacity:
        Actions per episode the columns hold before they grow (>= 1), e.g.
        the env's ``max_episode_steps``.
    """

    def __init__(self, num_rows: int, trace: bool = False, capacity: int = 64) -> None:
        if isinstance(num_rows, bool) or not isinstance(num_rows, (int, np.integer)) or num_rows < 1:
            raise ValueError(f"num_rows must be a positive integer, got {num_rows!r}")
        self.num_rows = int(num_rows)
        self.trace = bool(trace)
        self._capacity = max(1, int(capacity))
        self._states = np.zeros(self.num_rows, dtype=np.intp)  # states recorded per row, T + 1
        self._steps = np.zeros(self.num_rows, dtype=np.intp)  # actions recorded per row, T
        # per-state columns by info key, (num_rows, capacity + 1, ...); made at the first state
        self._columns: dict[str, np.ndarray] | None = None
        self._actions: np.ndarray | None = None  # (num_rows, capacity, width); made at the first action
        self._compute_ns = np.zeros((self.num_rows, self._capacity))  # (num_rows, capacity) [ns]
        # each action's mode report as the index of its (mode, task_space, transition) in _reports
        self._report_codes = np.zeros((self.num_rows, self._capacity), dtype=np.intp)
        self._reports = _ReportCodes()
        self._errors: dict[int, tuple[int, Any]] = {}  # row: (state index, the physics error it reported)
        self._all_rows = np.arange(self.num_rows)

    def observe_rows(self, info: Mapping[str, Any], rows: Sequence[int] | np.ndarray | None = None) -> None:
        """Record the next state of ``rows`` (``None``: every row) from a batched ``info`` of ``reset`` or ``step``.

        A row reports a physics error where ``info["_physics_error"]`` is true.
        """
        if rows is None:
            self._observe(info, self._all_rows, None)
        else:
            index = np.asarray(rows, dtype=np.intp)
            self._observe(info, index, index)

    def act_rows(
        self,
        rows: Sequence[int] | np.ndarray | None,
        actions: np.ndarray,
        descriptions: Sequence[Mapping[str, Any] | None] | ModeCodes | None,
        compute_ns: float,
    ) -> None:
        """Record the actions of ``rows`` (``None``: every row), shape ``(len(rows), width)``.

        ``descriptions`` are the rows' entries of ``policy.describe(state)``,
        or the rows' :class:`~mobman.controllers.base.ModeCodes` from
        ``policy.mode_codes(state)`` (``None``: a policy that reports no mode); ``compute_ns`` is each
        action's CPU time [ns].
        """
        index = self._all_rows if rows is None else np.asarray(rows, dtype=np.intp)
        self._act(index, actions, descriptions, compute_ns)

    def finish_row(self, row: int, terminated: bool, truncated: bool) -> EpisodeRecord:
        """The :class:`EpisodeRecord` of row ``row``'s episode; the row is then empty for its next episode.

        Raises
        ------
        ValueError
            As :meth:`EpisodeRecorder.finish`.
        """
        return self._finish(int(row), terminated, truncated, None)

    # ------------------------------------------------------------ columns
    def _observe(self, info: Mapping[str, Any], rows: int | np.ndarray, select: np.ndarray | None) -> None:
        """Write one state of ``rows``: ``info`` holds one row's values (``rows`` an int) or a batch's.

        ``select`` picks the rows' entries out of the batch's (``None``: the
        entries are the rows' already).
        """
        single = isinstance(rows, int)
        if self._columns is None:
            self._columns = self._new_columns(info, single)
        k = self._states[rows]  # each row's state index, s_k
        if (k if single else k.max()) > self._capacity:
            self._grow()
        for key, column in self._columns.items():
            value = info[key]
            column[rows, k] = value if select is None else value[select]
        error = info.get("physics_error")
        if error is not None:
            if isinstance(rows, int):
                self._errors[rows] = (int(k), error)
            else:
                flagged = rows[np.asarray(info["_physics_error"])[rows]]
                for row in flagged.tolist():
                    self._errors[row] = (int(self._states[row]), error[row])
        self._states[rows] += 1

    def _act(
        self,
        rows: int | np.ndarray,
        actions: Any,
        descriptions: Sequence[Mapping[str, Any] | None] | ModeCodes | None,
        compute_ns: float,
    ) -> None:
        single = isinstance(rows, int)
        if self._actions is None:
            width = int(np.size(actions)) if single else int(np.prod(np.shape(actions)[1:]))
            self._actions = np.zeros((self.num_rows, self._capacity, width))
        j = self._steps[rows]  # each row's action index, a_j
        if (j if single else j.max()) >= self._capacity:
            self._grow()
        self._actions[rows, j] = actions
        self._compute_ns[rows, j] = compute_ns
        # a report is kept as a small code, so no description outlives its step
        if descriptions is None:
            self._report_codes[rows, j] = self._reports.code(NO_MODE)
        elif isinstance(descriptions, ModeCodes):  # codes into a table: one lookup per table entry, not per row
            codes = self._reports.of_table(descriptions.reports)[descriptions.codes]
            self._report_codes[rows, j] = codes[0] if single else codes
        else:
            codes = self._reports.of(descriptions)
            self._report_codes[rows, j] = codes[0] if single else codes
        self._steps[rows] += 1

    def _new_columns(self, info: Mapping[str, Any], single: bool) -> dict[str, np.ndarray]:
        """One column per recorded key; the path columns when ``info`` has ``path_rate``, the trace's when tracing."""
        keys: tuple[str, ...] = (*STATE_KEYS, "ee_pos")
        if "path_rate" in info:
            keys += PATH_KEYS
        if self.trace:
            keys += TRACE_KEYS
        shape = (self.num_rows, self._capacity + 1)
        columns = {}
        for key in keys:
            value_shape = np.shape(info[key]) if single else np.shape(info[key])[1:]
            columns[key] = np.zeros((*shape, *value_shape))
        return columns

    def _grow(self) -> None:
        """Double the length of every column."""
        old, self._capacity = self._capacity, 2 * self._capacity
        columns = self._columns if self._columns is not None else {}
        for key, column in columns.items():
            grown = np.zeros((self.num_rows, self._capacity + 1, *column.shape[2:]))
            grown[:, : old + 1] = column
            columns[key] = grown
        if self._actions is not None:
            grown = np.zeros((self.num_rows, self._capacity, self._actions.shape[2]))
            grown[:, :old] = self._actions
            self._actions = grown
        for name in ("_compute_ns", "_report_codes"):
            column = getattr(self, name)
            grown = np.zeros((self.num_rows, self._capacity), dtype=column.dtype)
            grown[:, :old] = column
            setattr(self, name, grown)

    def _finish(self, row: int, terminated: bool, truncated: bool, path: Any) -> EpisodeRecord:
        """Row ``row``'s record (``path``: the placed path polyline kept when tracing a path-following episode)."""
        states, steps = int(self._states[row]), int(self._steps[row])
        if states != steps + 1:
            raise ValueError(f"an episode needs one more state than actions, got {states} states and {steps} actions")
        codes = self._report_codes[row, :steps]
        listed = codes.tolist()
        reports = self._reports.reports
        modes = tuple(map([report[0] for report in reports].__getitem__, listed))
        unknown = set(modes) - _MODE_SET - {None}
        if unknown:
            raise ValueError(f"policy reported modes {sorted(unknown)}; expected one of {MODES} or None")
        error = self._errors.pop(row, None)
        physics_error = error[1] if error is not None and error[0] == states - 1 else None
        columns = self._columns or {}

        def series(key: str) -> np.ndarray | None:
            column = columns.get(key)
            return None if column is None else column[row, :states].copy()

        def state_series(key: str) -> np.ndarray:  # one of STATE_KEYS or ee_pos: every record has it
            return columns[key][row, :states].copy()

        path_progress, path_rate = series("path_progress"), series("path_rate")
        record = EpisodeRecord(
            time=state_series("time"),
            ee_pos=state_series("ee_pos"),  # (T + 1, 2)
            distance=state_series("distance"),
            jpinv_norm=state_series("jpinv_norm"),
            joint_margin=state_series("joint_margin"),
            cost=state_series("cost"),
            is_success=columns["is_success"][row, :states] > 0.5,
            # (T, 2 + n), or (T, 3 + n) with the path rate
            actions=self._actions[row, :steps].copy() if steps and self._actions is not None else np.zeros((0, 0)),
            modes=modes,
            task_space=np.array([report[1] for report in reports], dtype=bool)[codes],
            transitions=tuple(map([report[2] for report in reports].__getitem__, listed)),
            compute_ns=self._compute_ns[row, :steps].copy(),
            terminated=bool(terminated),
            truncated=bool(truncated),
            physics_error=None if physics_error is None else str(physics_error),
            base_pose=series("base_pose"),
            q=series("q"),
            path_progress=path_progress,
            path_rate=path_rate,
            path=None
            if path_rate is None or path is None or not self.trace
            else np.array(path, dtype=float).reshape(-1, 2),
        )
        self._states[row] = self._steps[row] = 0
        return record


class EpisodeRecorder(BatchRecorder):
    """Collects the per-step record of one episode of a single env: a :class:`BatchRecorder` of one row.

    Per state, :meth:`observe` writes the entries of the ``info`` the
    records keep into the columns; per action, :meth:`act` the action, the
    mode report and the ``predict`` time.  :meth:`finish` builds the
    :class:`EpisodeRecord`, with the same code as a batch's rows.

    Parameters
    ----------
    trace:
        Also keep the platform pose and ``q`` of every state (for plots).
    path:
        The placed path polyline of the episode, shape ``(m, 2)`` [m], stored
        in the record when tracing a path-following episode.
    """

    def __init__(self, trace: bool = False, path: Any = None) -> None:
        super().__init__(1, trace=trace)
        self.path = path

    def observe(self, info: Mapping[str, Any]) -> None:
        """Record state ``s_k`` from an ``info`` dict of ``reset`` or ``step``."""
        self._observe(info, 0, None)

    def act(self, action: Any, description: Mapping[str, Any] | None, compute_ns: int) -> None:
        """Record action ``a_k``, the mode the policy reported for it and the CPU time ``predict`` took [ns].

        ``description`` is one entry of ``policy.describe(state)``; ``None``
        for a policy that reports no mode (then the action counts as
        task-space control).
        """
        self._act(0, np.reshape(action, -1), None if description is None else (description,), compute_ns)

    def finish(self, terminated: bool, truncated: bool) -> EpisodeRecord:
        """Build the :class:`EpisodeRecord` from the recorded columns.

        A physics error is read from the last state's ``info`` (the env
        truncates the episode at the step that reports it).

        Raises
        ------
        ValueError
            If the states are not one more than the actions, or a reported
            mode is not one of :data:`MODES` or ``None``.
        """
        return self._finish(0, terminated, truncated, self.path)
