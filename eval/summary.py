"""Aggregates over episodes, per policy, with 95% intervals and paired differences: ``summary.json``.

Layout of ``summary.json``::

    {
      "format": 1,
      "env_id": "mobman/Reach3R-v0",
      "env_kwargs": {...},
      "suite": {"seed": 0, "episodes": 1000, "fingerprint": "..."},
      "confidence": 0.95,
      "reference": "hybrid",
      "metrics": ["success", "time_to_goal", ...],   # every per-episode metric
      "policies": {
        "<label>": {
          "episodes": 1000,                       # episodes recorded for this policy
          "success_rate": {"value", "ci_low", "ci_high", "successes", "n", "method": "wilson"},
          "rates":        {"<metric>": <same keys as success_rate>, ...},
          "aggregates":   {"<metric>": {"mean", "ci_low", "ci_high", "median", "min", "max",
                                        "n", "n_missing", "n_infinite", "method": "bootstrap"}, ...},
          "paired_vs_reference": {"<metric>": {"mean_difference", "ci_low", "ci_high",
                                               "n_pairs", "method": "paired-bootstrap"}, ...}
        }, ...
      }
    }

* ``rates`` holds the 0/1 metrics (``success``, ``truncated``,
  ``physics_error``; ``success_rate`` repeats ``rates["success"]``): the
  share of episodes with a Wilson score interval.
* ``aggregates`` holds every metric (the 0/1 ones too, as means): the mean
  over the episodes where it is defined and finite, a percentile-bootstrap
  interval of that mean, and median / min / max; ``n_missing`` counts the
  episodes where it is undefined (``null`` in the log, e.g. ``time_to_goal``
  of a failure) and ``n_infinite`` those where it was infinite.
* ``paired_vs_reference`` (absent for the reference itself): mean of
  ``metric(policy) - metric(reference)`` over the episodes both ran (same
  initial condition), both values finite, with a paired bootstrap interval.

Path-following envs (``mobman/PathFollow*``) add five metrics to
``metrics`` and to every policy's ``aggregates`` (and paired differences):
``rms_tracking_error`` and ``max_tracking_error`` [m] (``||p_e - r(s)||``
over the steps that advance the path parameter), ``share_path_held`` (share
of steps with path rate 0), ``time_to_complete`` [s] (first time the path
parameter reaches the end; ``n_missing`` counts the episodes that never got
there) and ``final_path_progress`` (``s / L`` at the last state).  Their
``success`` is the env's: the end of the path reached with the tracking error
below the tolerance.

``max_hold_drift_m`` and ``max_hold_drift_p`` (in ``aggregates``) [m]: per
episode, the largest end-effector drift within one interval of mode ``m`` /
``p`` (:func:`mobman.controllers.convergence.hold_drifts`); ``n_missing``
counts the episodes of a policy without modes or that never entered that
mode.  ``max_action_change``: per episode, the largest one-step change of
any normalised action component, ``max_k ||a_{k+1} - a_k||_inf``, on the
actions as the policy returned them.

``us_per_action`` (in ``aggregates``) is the mean CPU time of one
``predict`` call [us], measured with :func:`time.process_time_ns` (every
thread of the process, so a policy's helper threads count) rather than wall
time: time the process spends descheduled while other workers or programs
share the cores does not count.  It is the policy's compute cost, not its
latency on an idle machine.

Metric names and units: :mod:`mobman.eval.metrics`.  Interval methods:
:mod:`mobman.eval.stats`.  ``null`` stands for ``nan`` and ``"inf"`` for an
infinite value (:mod:`mobman.eval.storage`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mobman.eval.metrics import RATE_METRICS
from mobman.eval.results import ResultsFolder, RunState
from mobman.eval.stats import CONFIDENCE, mean_summaries, paired_differences, rate_summary
from mobman.eval.storage import decode_float, write_json

SUMMARY_FORMAT = 1
#: Keys of an episode line that are not metrics.
LINE_KEYS = frozenset({"policy", "episode", "seed"})


def episode_table(lines: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, np.ndarray]]:
    """Per policy, per metric, the values ordered by episode index.

    Returns
    -------
    dict
        ``{label: {"episode": int array (k,), metric: float array (k,), ...}}``.
    """
    grouped: dict[str, list[Mapping[str, Any]]] = {}
    for line in lines:
        grouped.setdefault(str(line["policy"]), []).append(line)
    table: dict[str, dict[str, np.ndarray]] = {}
    for label, rows in grouped.items():
        rows = sorted(rows, key=lambda r: int(r["episode"]))
        names = [k for k in rows[0] if k not in LINE_KEYS]
        columns = {"episode": np.array([int(r["episode"]) for r in rows], dtype=int)}
        for name in names:
            columns[name] = np.array([decode_float(r.get(name)) for r in rows], dtype=float)
        table[label] = columns
    return table


def metric_order(table: Mapping[str, Mapping[str, np.ndarray]]) -> list[str]:
    """Metric names in the order of the first policy's columns, then any others."""
    order: list[str] = []
    for columns in table.values():
        for name in columns:
            if name != "episode" and name not in order:
                order.append(name)
    return order


def summarize(
    table: Mapping[str, Mapping[str, np.ndarray]],
    reference: str | None,
    confidence: float = CONFIDENCE,
) -> dict[str, Any]:
    """The ``policies`` part of ``summary.json`` from an :func:`episode_table`."""
    if reference is not None and reference not in table:
        raise ValueError(f"reference {reference!r} has no recorded episodes; recorded: {sorted(table)}")
    names = metric_order(table)
    policies: dict[str, Any] = {}
    for label, columns in table.items():
        entry: dict[str, Any] = {"episodes": int(columns["episode"].size), "rates": {}, "aggregates": {}}
        present = [name for name in names if name in columns]
        for name in present:
            if name in RATE_METRICS:
                values = columns[name]
                entry["rates"][name] = rate_summary(values[np.isfinite(values)] > 0.5, confidence)
        entry["aggregates"] = mean_summaries({name: columns[name] for name in present}, confidence)
        entry["success_rate"] = entry["rates"].get("success")
        if reference is not None and label != reference:
            ref = table[reference]
            common, mine, theirs = np.intersect1d(columns["episode"], ref["episode"], return_indices=True)
            entry["paired_vs_reference"] = paired_differences(
                {name: (columns[name][mine], ref[name][theirs]) for name in present if name in ref}, confidence
            )
            entry["paired_episodes"] = int(common.size)
        policies[label] = {"episodes": entry.pop("episodes"), "success_rate": entry.pop("success_rate"), **entry}
    return {"confidence": confidence, "reference": reference, "metrics": names, "policies": policies}


def write_summary(out_dir: str | os.PathLike, reference: str | None = None) -> dict[str, Any]:
    """Compute the summary of a results folder from its log and write ``summary.json`` atomically.

    Only episodes of the stored suite count.  ``reference`` defaults to the
    previous summary's reference, else the first policy of ``run.json``.  The
    folder's :func:`~mobman.eval.storage.exclusive_lock` is held while the
    log is read and the summary written (a run writing the folder refuses
    this, and this refuses such a run); nothing the folder names is imported.

    Raises
    ------
    ValueError
        If the folder holds no results, its log is damaged
        (:class:`~mobman.eval.storage.DamagedLogError`, naming the file and
        line) or ``reference`` is not one of its policies.
    FolderLockedError
        If another process is writing the folder.
    """
    folder = ResultsFolder(out_dir)
    state = folder.load()  # first: refuses (and creates nothing in) a folder without results
    with folder.lock():
        return write_run_summary(folder, state, folder.completed(state.suite), reference)


def write_run_summary(
    folder: ResultsFolder,
    state: RunState,
    done: Mapping[tuple[str, int], Mapping[str, Any]],
    reference: str | None = None,
) -> dict[str, Any]:
    """:func:`write_summary` for a writer that holds the folder's lock and has what it would read back.

    ``state`` is the folder's :class:`~mobman.eval.results.RunState` and
    ``done`` its log's lines of the suite by (policy, episode), as
    :meth:`~mobman.eval.results.ResultsFolder.completed` gives them: the
    evaluation that just wrote them passes its own, instead of reading its
    suite and log back.
    """
    out_dir = folder.path
    lines = list(done.values())
    table = episode_table(lines)
    order = [label for label in state.policies if label in table]
    table = {label: table[label] for label in order}
    if reference is None:
        reference = _previous_reference(folder.summary_file)
    if reference is not None and reference not in table:
        if reference in state.policies:
            raise ValueError(f"reference {reference!r} has no recorded episodes in {out_dir}")
        raise ValueError(f"reference {reference!r} is not a policy of {out_dir}; policies: {list(state.policies)}")
    if reference is None and order:
        reference = order[0]
    summary = {
        "format": SUMMARY_FORMAT,
        "env_id": state.env_id,
        "env_kwargs": state.env_kwargs,
        "suite": {"seed": state.suite.seed, "episodes": len(state.suite), "fingerprint": state.suite.fingerprint},
        **summarize(table, reference),
    }
    write_json(folder.summary_file, summary)
    return summary


def _previous_reference(path: Path) -> str | None:
    from mobman.eval.storage import read_json

    try:
        value = read_json(path).get("reference")
    except (OSError, ValueError, AttributeError):
        return None
    return value if isinstance(value, str) else None
