"""The results folder of an evaluation: its layout, its lock and what it holds.

One :class:`ResultsFolder` opens, loads, locks and lists a folder that
:func:`mobman.eval.runner.evaluate` writes and that
:mod:`mobman.eval.summary`, :mod:`mobman.eval.report` and
``mobman-eval repair`` read.  Every file but the log is written atomically
(see :mod:`mobman.eval.storage`)::

    suite.json       the initial conditions (mobman.eval.suite)
    run.json         env id, env kwargs, policy recipes, every command run
                     into the folder with the package versions it ran with
                     and, once its episodes are done, their wall and CPU
                     time ("timing"; CPU time counts the worker processes)
    episodes.jsonl   one line per (policy, episode): all metrics of
                     mobman.eval.metrics plus "policy", "episode", "seed"
    traces/          per-step traces of the traced episodes (for plots)
    summary.json     aggregates (mobman.eval.summary)
    .lock            the writer's lock (mobman.eval.storage.exclusive_lock)
    episodes.damaged.jsonl
                     log lines set aside by :meth:`ResultsFolder.repair` (kept)

A folder belongs to one env id, one env configuration and one suite seed;
anything else is refused (:class:`ResultsConflictError`).  One process writes
a folder at a time (:meth:`ResultsFolder.lock`).  A log line that cannot be
read back stops every reader with an error naming the file and the line
(:meth:`ResultsFolder.completed`); :meth:`ResultsFolder.repair` sets such lines
aside so that the same command re-runs their episodes.  The env id is stored
as given (a ``module:id`` included); reading a folder back imports nothing it
names.
"""

from __future__ import annotations

import contextlib
import os
import shlex
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from mobman.eval.policies import PolicySpec
from mobman.eval.storage import DamagedLogError, JsonLines, exclusive_lock, read_json, write_json
from mobman.eval.suite import Suite, canonical_env_kwargs, generate_suite

SUITE_FILE = "suite.json"
RUN_FILE = "run.json"
EPISODES_FILE = "episodes.jsonl"
#: Log lines set aside by :meth:`ResultsFolder.repair` (appended, never overwritten).
DAMAGED_FILE = "episodes.damaged.jsonl"
SUMMARY_FILE = "summary.json"
TRACES_DIR = "traces"


class ResultsConflictError(ValueError):
    """The results folder holds results of another env, configuration or suite."""


@dataclass
class RunState:
    """What a results folder holds: loaded by :meth:`ResultsFolder.load`, opened by :meth:`ResultsFolder.open`."""

    out_dir: Path
    env_id: str
    env_kwargs: dict[str, Any]
    suite: Suite
    policies: dict[str, PolicySpec]
    commands: list[dict[str, Any]]

    def save(self) -> None:
        """Write ``suite.json`` and ``run.json``."""
        self.suite.save(self.out_dir / SUITE_FILE)
        self.save_run()

    def save_run(self) -> None:
        """Write ``run.json`` (the suite as stored)."""
        write_json(
            self.out_dir / RUN_FILE,
            {
                "env_id": self.env_id,
                "env_kwargs": self.env_kwargs,
                "suite_seed": self.suite.seed,
                "suite_episodes": len(self.suite),
                "policies": {label: spec.to_json() for label, spec in self.policies.items()},
                "commands": self.commands,
            },
        )


def episode_line_problem(line: Mapping[str, Any]) -> str | None:
    """What is wrong with one parsed line of ``episodes.jsonl``, or ``None`` if it can be read back.

    A line needs ``policy`` (a string), ``episode`` (an integer >= 0) and
    ``seed`` (an integer); every other field is a metric: a number, ``null``
    (``nan``), ``"inf"`` or ``"-inf"`` (:mod:`mobman.eval.storage`).
    """
    for key in ("policy", "episode", "seed"):
        if key not in line:
            return f"the record has no {key!r}"
    if not isinstance(line["policy"], str) or not line["policy"]:
        return f"'policy' is {line['policy']!r}, not a non-empty string"
    for key in ("episode", "seed"):
        value = line[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            return f"{key!r} is {value!r}, not an integer >= 0"
    for key, value in line.items():
        if key in ("policy", "episode", "seed") or value is None or value in ("inf", "-inf"):
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"metric {key!r} is {value!r}, not a number, null, 'inf' or '-inf'"
    return None


class ResultsFolder:
    """One results folder: where its files are, who may write it, and what it holds.

    Parameters
    ----------
    path:
        The folder (it need not exist yet: :meth:`open` creates its files).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"ResultsFolder({str(self.path)!r})"

    # ------------------------------------------------------------ layout
    @property
    def suite_file(self) -> Path:
        return self.path / SUITE_FILE

    @property
    def run_file(self) -> Path:
        return self.path / RUN_FILE

    @property
    def episodes_file(self) -> Path:
        return self.path / EPISODES_FILE

    @property
    def damaged_file(self) -> Path:
        return self.path / DAMAGED_FILE

    @property
    def summary_file(self) -> Path:
        return self.path / SUMMARY_FILE

    @property
    def traces_dir(self) -> Path:
        return self.path / TRACES_DIR

    def trace_path(self, spec: PolicySpec, index: int) -> Path:
        """Where the trace of ``spec`` on episode ``index`` is stored."""
        return self.traces_dir / f"{spec.slug}-{index:05d}.json"

    def log(self) -> JsonLines:
        """The episode log, ``episodes.jsonl``."""
        return JsonLines(self.episodes_file)

    def holds_results(self) -> bool:
        """Whether the folder has ``run.json`` and ``suite.json``, what every reader needs."""
        return self.run_file.is_file() and self.suite_file.is_file()

    def _check_holds_results(self) -> None:
        if not self.holds_results():
            raise ValueError(f"{self.path} holds no evaluation results (no {RUN_FILE} and {SUITE_FILE})")

    # -------------------------------------------------------------- lock
    @contextlib.contextmanager
    def lock(self) -> Iterator[ResultsFolder]:
        """Hold the folder's writer lock (:func:`~mobman.eval.storage.exclusive_lock`, re-entrant in one process).

        Raises :class:`~mobman.eval.storage.FolderLockedError` at once if
        another process holds it.
        """
        with exclusive_lock(self.path, "results folder"):
            yield self

    # --------------------------------------------------------- read back
    def load(self) -> RunState:
        """Read ``run.json`` and ``suite.json`` (``ValueError`` if missing or malformed)."""
        self._check_holds_results()
        try:
            data = read_json(self.run_file)
            policies = {label: PolicySpec.from_json(spec) for label, spec in data["policies"].items()}
            return RunState(
                self.path,
                str(data["env_id"]),
                dict(data["env_kwargs"]),
                Suite.load(self.suite_file),
                policies,
                list(data.get("commands", [])),
            )
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(f"{self.path}/{RUN_FILE} is malformed: {error}") from None

    def open(
        self,
        env_id: str,
        env_kwargs: Mapping[str, Any],
        episodes: int,
        seed: int,
        specs: Sequence[PolicySpec],
    ) -> RunState:
        """Create or reopen the folder for this env, configuration, suite seed and policies (nothing written yet).

        A larger ``episodes`` than stored extends the suite (its first
        conditions do not change).

        Raises
        ------
        ResultsConflictError
            If the folder holds results of another env id, env configuration,
            suite or policy recipe under the same label.
        """
        out = self.path
        kwargs = canonical_env_kwargs(env_kwargs)
        if out.exists() and not out.is_dir():
            raise ResultsConflictError(f"--out {out} exists and is not a directory")
        if not (self.run_file.exists() or self.suite_file.exists() or self.episodes_file.exists()):
            suite = generate_suite(env_id, episodes, seed, kwargs)
            state = RunState(out, env_id, kwargs, suite, {}, [])
        else:
            state = self.load()
            stored = state.suite
            if state.env_id != env_id:
                raise ResultsConflictError(
                    f"{out} holds results of env {state.env_id}, not {env_id}; choose another --out"
                )
            if state.env_kwargs != kwargs:
                raise ResultsConflictError(
                    f"{out} holds results with env kwargs {state.env_kwargs}, not {kwargs}; choose another --out"
                )
            if stored.seed != seed:
                raise ResultsConflictError(
                    f"{out} holds results of a different suite (seed {stored.seed}, not {seed}); choose another --out"
                )
            if episodes > len(stored):
                suite = generate_suite(env_id, episodes, seed, kwargs)
                if suite.conditions[: len(stored)] != stored.conditions:
                    raise ResultsConflictError(
                        f"{out} holds results of a different suite: its {len(stored)} stored initial conditions "
                        "differ from those the env draws now from the same seed (env changed?); choose another --out"
                    )
                state.suite = suite
        for spec in specs:
            known = state.policies.get(spec.label)
            if known is not None and known.fingerprint is None:
                known = replace(known, fingerprint=spec.fingerprint)  # stored before specs carried it: not known
            if known is not None and known != spec:
                if replace(known, fingerprint=spec.fingerprint) == spec:
                    raise ResultsConflictError(
                        f"{out} holds results of {spec.label!r} from another model at {spec.source} (fingerprint "
                        f"{known.fingerprint}, now {spec.fingerprint}): it has been retrained or resumed since they "
                        "were scored; choose another --out for the new model"
                    )
                raise ResultsConflictError(
                    f"{out} holds results of another policy labelled {spec.label!r} ({known.kind} {known.source}); "
                    "choose another --out"
                )
            state.policies[spec.label] = spec
        return state

    def completed(self, suite: Suite) -> dict[tuple[str, int], dict[str, Any]]:
        """Episode lines of the log that belong to ``suite`` (index and reset seed match), by (policy, episode).

        Raises
        ------
        DamagedLogError
            If a complete line of the log cannot be read back (not JSON, not an
            object, a missing or mistyped field): the message names the file,
            the line and what is wrong, and tells how to repair the folder
            (:meth:`repair`).  A partial last line, left by a run killed
            mid-write, is not damage: it is ignored, and the next run trims it.
        """
        log = self.log()
        lines, _ = log.scan(check=episode_line_problem)
        damaged = [line for line in lines if line.problem is not None]
        if damaged:
            raise DamagedLogError(log.path, damaged, advice=self.repair_advice())
        done: dict[tuple[str, int], dict[str, Any]] = {}
        for entry in lines:
            line = entry.record
            if line is None:  # only a damaged line has none, and those raised above
                continue
            index = line["episode"]
            if index < len(suite) and suite.conditions[index].seed == line["seed"]:
                done[(line["policy"], index)] = line
        return done

    # ------------------------------------------------------------ repair
    def repair_advice(self) -> str:
        """How to recover from damaged lines in the log, for error messages."""
        return (
            f"run 'mobman-eval repair {shlex.quote(str(self.path))}' to move the damaged lines to {DAMAGED_FILE} "
            "(kept) and then the same evaluation command again to re-run exactly those episodes"
        )

    def repair(self) -> dict[str, Any]:
        """Move the damaged lines of the log to ``episodes.damaged.jsonl``, under the folder's lock.

        The damaged lines (see :meth:`completed`) and a partial last line are
        appended to :data:`DAMAGED_FILE`, which keeps everything ever moved
        there, and the log is rewritten atomically without them.  Running the
        same evaluation command again then re-runs exactly the episodes whose
        lines were moved; ``summary.json`` keeps its earlier figures until that
        run rewrites it.  Nothing is imported or built from the folder's contents.

        Returns
        -------
        dict
            ``{"damaged": [line numbers], "partial_last_line": bool, "kept": int,
            "moved_to": path}``.

        Raises
        ------
        ValueError
            If the folder holds no evaluation results.
        FolderLockedError
            If another process is writing the folder.
        """
        self._check_holds_results()
        with self.lock():
            log = self.log()
            lines, tail = log.scan(check=episode_line_problem)
            damaged = [line for line in lines if line.problem is not None]
            log.move_out(damaged, self.damaged_file, tail=True)
        return {
            "damaged": [line.number for line in damaged],
            "partial_last_line": bool(tail),
            "kept": len(lines) - len(damaged),
            "moved_to": str(self.damaged_file),
        }
