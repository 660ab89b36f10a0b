"""Train every algorithm with several seeds, then score all final models and the controllers on one suite.

Each (algorithm, seed) run trains in its own ``mobman-train`` process, one
after another, into ``OUT/runs/<algo>_seed<seed>``; a finished run is kept,
an unfinished one is resumed, so the script can be interrupted and started
again.  An existing run of other settings than the grid's is refused, naming
the differences (:func:`kept_run_problem`).  Then one ``mobman-eval`` call scores every run directory beside the
model-based controllers on the same seeded suite, into ``OUT/eval``.

Usage::

    python -m mobman.training.compare [--algos ppo sac td3 tqc crossq ppo-penalty ppo-lagrangian] [--seeds 3]
                                      [--framework jax ppo=torch] [--conf-file ppo=FILE]
                                      [--timesteps 300000 ppo=2000000]
                                      [--env mobman/Reach3R-v0] [--env-kwargs KEY=VALUE ...]
                                      [--train-env-kwargs [ALGO:]KEY=VALUE ...]
                                      [--backends kinematic pymunk]
                                      [--vec-env dummy] [--controllers hybrid pinv] [--episodes 100]
                                      [--out results/compare] [--no-train] [--stochastic] [--batch-models]
                                      [--parallel N]
                                      [--save-freq N] [--hyperparams KEY=VALUE ...] [--no-report] [--no-animation]
                                      [--ray ADDRESS [--storage ROOT] [--cpus-per-run N] [--retries N]]

``--algos`` also takes the :data:`VARIANTS`, PPO with the constraint-aware
options (``ppo-penalty``: the env's penalty weights; ``ppo-lagrangian``: a
Lagrangian multiplier on the cost; ``ppo-joint-penalty``: 10 per step within
epsilon of a joint limit, no singularity price), trained into ``<variant>_seed<seed>``
and tabulated under their own names.  ``--framework``, ``--conf-file`` and
``--timesteps`` take one value for every run or ``ALGO=VALUE`` items
(``--framework jax ppo=torch``: SBX for all but PPO).  ``--train-env-kwargs`` adds the
reward's and the observation's env keywords (:data:`TRAIN_ONLY_KEYS`) to the
training of every run or, as ``ALGO:KEY=VALUE``, of one algorithm's runs
(``ppo:success_bonus=50 sac:goal_features=True``); the evaluation keeps
``--env-kwargs``, so every run is scored on the same suite (a run trained
with the goal features appends them itself).  ``--backends
kinematic pymunk`` trains and scores the whole grid once per backend
(``backend=<b>`` added to the env keywords), into ``OUT/runs/<backend>/``
and ``OUT/eval/<backend>/`` (:func:`runs_folder`, :func:`eval_folder`), in
one table with a backend column.

The full comparison (default budgets: 2M PPO steps, 300k for the others, per
seed) takes hours on a few cores; ``--timesteps 500 --seeds 1`` checks the
pipeline end to end in minutes.  ``--parallel N`` trains N runs at once (each
with one torch thread, its output in ``OUT/logs``): off-policy training is
bound by its gradient steps on one core, so N cores give about N times the
runs per hour.  ``--no-train`` scores and tabulates only the
runs that have finished, training nothing (while other runs are still going).
``--stochastic`` also scores every run with actions sampled from its policy
(``mobman-eval --stochastic``, seeded per episode) beside the deterministic
actions that SB3 evaluates by default; the tables then show both.  TD3 runs
are scored once: their policy is deterministic.  ``--no-report`` and
``--no-animation`` are handed to ``mobman-eval``: the figures and animations
of ``OUT/eval/report.md`` take most of its time when the suite is small, and
``mobman-eval report OUT/eval`` draws the figures later from the stored results (animations come
only from ``mobman-eval run``: a report builds no policy from a results folder).

``--ray ADDRESS`` trains the runs as tasks on a Ray cluster instead of this
machine's processes (:class:`mobman.training.cluster.RayTrainer`; ``local``
starts Ray on this machine): each run asks for the CPUs it needs, runs the
same ``mobman-train`` command on a node, into ``ROOT/runs/<algo>_seed<seed>``
under ``--storage ROOT`` (default ``--out``), a folder every node mounts at the
same path, and is retried from its newest checkpoint when its node dies.
The evaluation then runs as ``mobman-eval --ray ADDRESS`` (locally for
``local``), and the tables are those of a local comparison.  Before anything
starts, an address where no cluster answers, a storage root that a node cannot
write and runs asking for more CPUs than the largest node has are refused.
Without ``--ray`` nothing imports Ray.

Every child (each ``mobman-train``, the ``mobman-eval`` call) ends with this
script: Ctrl-C reaches them as it reaches the script, SIGTERM is handed on to
them as an interrupt, so either way each run saves a checkpoint and stays
resumable, and a script killed outright (SIGKILL) takes them with it (see
:class:`ChildProcesses`).

At the end a table gives, per run, the steps trained, the training rate of its
last session and the success rate with its 95 % interval, and per algorithm
the mean over seeds against the success targets of :data:`TARGETS`; both are
also stored in ``OUT/compare.json``.  Each command on a folder (a session) adds
its start, wall time (training, then scoring) and end to the folder's
``sessions`` there, interrupted ones included (:class:`Session`), and the
table's last line adds them up: the whole comparison's wall time however often
it was resumed.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mobman.envs.arguments import non_negative_int, parse_assignments, positive_int
from mobman.envs.ids import resolve_env_id
from mobman.training.algorithms import DEFAULT_FRAMEWORK, get_algorithm
from mobman.training.environment import VEC_ENVS
from mobman.training.runs import atomic_write_json, is_run_dir, read_run_info, read_zoo_yaml

PROG = "python -m mobman.training.compare"

#: ``prctl`` option that sends the calling process a signal when its parent thread ends (Linux, ``<sys/prctl.h>``).
PR_SET_PDEATHSIG = 1

#: Exit status after SIGTERM (128 + the signal's number, as a shell reports it).
TERMINATED_STATUS = 128 + signal.SIGTERM

#: Source of the fallback watchdog: it reads ``+pid`` / ``-pid`` lines and, at
#: end of input (its parent has ended, however), kills the pids still listed.
WATCHDOG_SOURCE = """
import os, signal, sys
signal.signal(signal.SIGINT, signal.SIG_IGN)
alive = set()
for line in sys.stdin:
    sign, pid = line[:1], int(line[1:])
    (alive.add if sign == "+" else alive.discard)(pid)
for pid in alive:
    try:
        os.kill(pid, getattr(signal, "SIGKILL", signal.SIGTERM))
    except OSError:
        pass
"""

#: Success targets: algorithm -> (success rate on the harness's suite, steps within which to reach it).
TARGETS = {"ppo": (0.90, 2_000_000), "sac": (0.90, 300_000), "tqc": (0.90, 300_000), "crossq": (0.90, 300_000)}


@dataclass(frozen=True)
class Variant:
    """A named run of the grid beside the algorithms: an algorithm trained with more options."""

    algo: str
    #: env keywords added to ``--env-kwargs`` for training (the evaluation env keeps the grid's own)
    env_kwargs: tuple[str, ...] = ()
    #: more ``mobman-train`` arguments
    train_args: tuple[str, ...] = ()


#: Variants ``--algos`` takes beside the algorithms: the constraint-aware PPO options of the training guide
#: (the env's penalties; a Lagrangian multiplier on ``info["cost"]`` with a budget of 5 % of steps; a
#: ten times heavier price on a step within epsilon of a joint limit alone, which keeps every step inside F).
VARIANTS = {
    "ppo-penalty": Variant("ppo", env_kwargs=("singularity_penalty=1.0", "constraint_penalty=1.0")),
    "ppo-lagrangian": Variant("ppo", train_args=("--lagrangian-budget", "0.05")),
    "ppo-joint-penalty": Variant("ppo", env_kwargs=("constraint_penalty=10.0",)),
}


def base_algorithm(name: str) -> str:
    """The ``mobman-train --algo`` of a grid name (an algorithm, or a :data:`VARIANTS` name)."""
    return VARIANTS[name].algo if name in VARIANTS else name


def per_algorithm(
    values: Sequence[str] | None, option: str, names: Sequence[str], strict: bool = True
) -> dict[str, str]:
    """``VALUE`` (every name) and ``NAME=VALUE`` items of ``option`` as name -> value for the grid ``names``.

    A ``NAME`` is a grid name or its algorithm (``ppo=torch`` also reaches
    ``ppo-penalty``); a grid name wins over its algorithm, which wins over a
    bare value.  ``strict=False`` looks one run up in the whole grid's items
    without checking them (done once for the grid).

    Raises
    ------
    ValueError
        Naming the item, for two bare values or a ``NAME`` the grid lacks (``strict``).
    """
    default: str | None = None
    named: dict[str, str] = {}
    for item in values or ():
        name, sep, value = item.partition("=")
        if not sep:
            if default is not None and strict:
                raise ValueError(f"{option}: two values for every algorithm ({default!r}, {item!r})")
            default = item
            continue
        if strict:
            check_in_grid(option, item, name, names)
        named[name] = value
    chosen = {}
    for name in names:
        found = named.get(name, named.get(base_algorithm(name), default))
        if found is not None:
            chosen[name] = found
    return chosen


#: Env keywords ``--train-env-kwargs`` takes: the reward's and the observation's, which leave the suite's
#: starts and dynamics as they are (a run trained with ``goal_features=True`` is scored on envs without them).
TRAIN_ONLY_KEYS = ("reward_type", "success_bonus", "singularity_penalty", "constraint_penalty", "goal_features")


def training_env_kwargs(values: Sequence[str] | None, name: str) -> list[str]:
    """The ``--train-env-kwargs`` items (``KEY=VALUE``, ``ALGO:KEY=VALUE``) that reach the grid name ``name``.

    As for :func:`per_algorithm`, an item scoped to the grid name wins over
    one scoped to its algorithm, which wins over an unscoped one.  Checked
    by :func:`check_training_env_kwargs`.
    """
    ranked: dict[str, tuple[int, str]] = {}
    for item in values or ():
        scope, key, value = _scoped_item(item)
        rank = 0 if scope is None else 2 if scope == name else 1 if scope == base_algorithm(name) else -1
        if rank >= 0 and rank >= ranked.get(key, (-1, ""))[0]:
            ranked[key] = (rank, value)
    return [f"{key}={value}" for key, (_, value) in ranked.items()]


def _scoped_item(item: str) -> tuple[str | None, str, str]:
    """``[ALGO:]KEY=VALUE`` as (scope or ``None``, key, value text)."""
    assignment, scope = item, None
    head, colon, tail = item.partition(":")
    if colon and "=" not in head:
        scope, assignment = head, tail
    key, sep, value = assignment.partition("=")
    if not sep or not key.strip().isidentifier():
        raise ValueError(f"--train-env-kwargs: expected KEY=VALUE or ALGO:KEY=VALUE, got {item!r}")
    return scope, key.strip(), value


def check_training_env_kwargs(values: Sequence[str] | None, names: Sequence[str]) -> None:
    """Refuse a ``--train-env-kwargs`` item of another shape, scope, key or value, naming it."""
    for item in values or ():
        scope, key, value = _scoped_item(item)
        if scope is not None:
            check_in_grid("--train-env-kwargs", item, scope, names)
        if key not in TRAIN_ONLY_KEYS:
            raise ValueError(
                f"--train-env-kwargs: {item!r} sets {key!r}; it takes the reward's and the observation's keywords "
                f"({', '.join(TRAIN_ONLY_KEYS)}), the others go in --env-kwargs (training and evaluation)"
            )
        parse_assignments([f"{key}={value}"], "--train-env-kwargs")


def check_in_grid(option: str, item: str, name: str, names: Sequence[str]) -> None:
    """Refuse an ``option`` item naming ``name`` when it is neither a grid name nor one's algorithm."""
    if name not in names and name not in {base_algorithm(n) for n in names}:
        raise ValueError(f"{option}: {item!r} names {name!r}, which is not in --algos ({' '.join(names)})")


def runs_folder(root: Path, backend: str | None = None) -> Path:
    """Where a grid's run directories live: ``ROOT/runs``, with ``--backends`` ``ROOT/runs/<backend>``."""
    return root / "runs" / backend if backend else root / "runs"


def eval_folder(out: Path, backend: str | None = None) -> Path:
    """Where a grid's evaluation goes: ``OUT/eval``, with ``--backends`` ``OUT/eval/<backend>``."""
    return out / "eval" / backend if backend else out / "eval"


def grid_env_kwargs(args: argparse.Namespace, backend: str | None, extra: Sequence[str] = ()) -> list[str]:
    """The ``--env-kwargs`` items of a run's training or evaluation: the grid's, ``extra``, then the backend."""
    return [*(args.env_kwargs or ()), *extra, *([f"backend={backend}"] if backend else [])]


def run_env_kwargs(args: argparse.Namespace, algo: str, backend: str | None) -> list[str]:
    """The ``--env-kwargs`` items one run of the grid name ``algo`` trains with: the grid's, its variant's,
    its ``--train-env-kwargs``, then the backend."""
    extra = [*VARIANTS.get(algo, Variant(algo)).env_kwargs, *training_env_kwargs(args.train_env_kwargs, algo)]
    return grid_env_kwargs(args, backend, extra)


def eval_command() -> list[str]:
    """How to call the evaluation harness: the ``mobman-eval`` script, else its module."""
    script = shutil.which("mobman-eval")
    return [script] if script else [sys.executable, "-m", "mobman.eval"]


def train_command(
    algo: str, seed: int, run_dir: Path, args: argparse.Namespace, backend: str | None = None, check: bool = True
) -> list[str]:
    """The ``mobman-train`` command that creates, resumes or skips one run (``[]``: already finished).

    ``algo`` is a grid name (an algorithm or a :data:`VARIANTS` name);
    ``backend`` adds ``backend=<backend>`` to the env keywords (``--backends``).
    With ``check``, an existing run of other settings (:func:`kept_run_problem`)
    raises ``ValueError`` naming the differences, instead of being kept or resumed.
    """
    base = [sys.executable, "-m", "mobman.training", *(["--no-progress-bar"] if args.no_progress_bar else [])]
    timesteps = per_algorithm(args.timesteps, "--timesteps", [algo], strict=False).get(algo)
    if is_run_dir(run_dir):
        info = read_run_info(run_dir)
        problem = kept_run_problem(run_dir, info, algo, seed, args, backend) if check else None
        if problem is not None:
            raise ValueError(
                f"{run_dir} holds a run of other settings than this grid's {algo} seed {seed}: {problem}; "
                "give another --out, or move the run away"
            )
        target = positive_int(timesteps) if timesteps else info["n_timesteps"]
        if info.get("status") == "finished" and info["num_timesteps"] >= target:
            return []
        extra = ["--timesteps", timesteps] if timesteps else []
        return [*base, "--resume", str(run_dir), *extra]
    variant = VARIANTS.get(algo, Variant(algo))
    command = [*base, "--algo", variant.algo, "--env", args.env, "--seed", str(seed), "--out", str(run_dir)]
    framework = per_algorithm(args.framework, "--framework", [algo], strict=False).get(algo)
    if framework:
        command += ["--framework", framework]
    conf_file = per_algorithm(args.conf_file, "--conf-file", [algo], strict=False).get(algo)
    if conf_file:
        command += ["--conf-file", conf_file]
    if timesteps:
        command += ["--timesteps", timesteps]
    env_kwargs = run_env_kwargs(args, algo, backend)
    if env_kwargs:
        command += ["--env-kwargs", *env_kwargs]
    if args.n_envs:
        command += ["--n-envs", str(args.n_envs)]
    if args.eval_freq is not None:
        command += ["--eval-freq", str(args.eval_freq)]
    if args.save_freq is not None:
        command += ["--save-freq", str(args.save_freq)]
    if args.hyperparams:
        command += ["--hyperparams", *args.hyperparams]
    if args.vec_env:
        command += ["--vec-env", args.vec_env]
    return [*command, *variant.train_args]


def kept_run_problem(
    run_dir: Path, info: dict[str, Any], algo: str, seed: int, args: argparse.Namespace, backend: str | None
) -> str | None:
    """How the existing run in ``run_dir`` differs from the grid's ``algo`` seed ``seed``; ``None`` if it does not.

    A kept or resumed run must be the one the command would train: its
    algorithm, framework, env id, seed, hyper-parameter file, Lagrangian
    option and every env keyword the grid sets, and no env keyword beyond
    those and its YAML entry's own.  The steps may differ (a run is resumed
    up to ``--timesteps``).
    """
    variant = VARIANTS.get(algo, Variant(algo))
    framework = per_algorithm(args.framework, "--framework", [algo], strict=False).get(algo) or DEFAULT_FRAMEWORK
    conf_file = per_algorithm(args.conf_file, "--conf-file", [algo], strict=False).get(algo)
    problems = []
    expected = {"algo": variant.algo, "framework": framework, "seed": seed}
    expected["hyperparams_file"] = Path(conf_file).name if conf_file else None
    for key, value in expected.items():
        stored = info.get(key) if key != "framework" else info.get(key) or DEFAULT_FRAMEWORK
        if stored != value:
            problems.append(f"{key} {stored!r}, not {value!r}")
    if info.get("env_id") not in {args.env, resolve_env_id(args.env).id}:
        problems.append(f"env {info.get('env_id')!r}, not {args.env!r}")
    lagrangian = "--lagrangian-budget" in variant.train_args
    if bool(info.get("lagrangian")) != lagrangian:
        problems.append("a Lagrangian multiplier" if not lagrangian else "no Lagrangian multiplier")
    wanted = parse_assignments(run_env_kwargs(args, algo, backend), "--env-kwargs")
    stored_kwargs = dict(info.get("env_kwargs") or {})
    for key, value in wanted.items():
        if key not in stored_kwargs:
            problems.append(f"no {key}, not {key}={value!r}")
        elif stored_kwargs[key] != value:
            problems.append(f"{key}={stored_kwargs[key]!r}, not {value!r}")
    entry = (read_zoo_yaml(run_dir / "config.yml") or {}).get("env_kwargs")
    own = set(entry) if isinstance(entry, dict) else set()
    for key in sorted(set(stored_kwargs) - set(wanted) - own):
        problems.append(f"{key}={stored_kwargs[key]!r}, which the grid does not set")
    return "; ".join(problems) or None


def evaluation_command(
    run_dirs: list[Path], sampled: list[Path], eval_dir: Path, args: argparse.Namespace, backend: str | None = None
) -> list[str]:
    """The ``mobman-eval`` call that scores ``run_dirs`` (``sampled`` also with sampled actions) and the controllers.

    ``backend`` adds ``backend=<backend>`` to the env keywords, as for the runs' training.
    """
    command = [*eval_command(), "--env", args.env]
    for run_dir in run_dirs:
        command += ["--policy", str(run_dir), *(["--stochastic", str(run_dir)] if run_dir in sampled else [])]
    for name in args.controllers:
        command += ["--policy", name]
    env_kwargs = grid_env_kwargs(args, backend)
    if env_kwargs:
        command += ["--env-kwargs", *env_kwargs]
    command += ["--episodes", str(args.episodes), "--seed", str(args.eval_seed), "--out", str(eval_dir)]
    if args.ray is not None:
        from mobman.eval.cluster import LOCAL_ADDRESS

        if args.ray != LOCAL_ADDRESS:
            command += ["--ray", args.ray]
    if args.batch_models:
        command.append("--batch-models")
    if args.no_report:
        command.append("--no-report")
    if args.no_animation:
        command.append("--no-animation")
    if args.no_progress_bar:
        command.append("--no-progress")
    return command


def wants_sampled(run_dir: Path, args: argparse.Namespace) -> bool:
    """Whether ``run_dir`` is also scored with sampled actions (``--stochastic``, and a stochastic policy)."""
    info = read_run_info(run_dir)
    return (
        bool(args.stochastic)
        and get_algorithm(info["algo"], info.get("framework", DEFAULT_FRAMEWORK)).stochastic_policy
    )


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that the script stops as on Ctrl-C (its children get SIGINT)."""


def _raise_terminated(signum: int, frame: Any) -> None:
    # later SIGTERMs are ignored while the children save their checkpoints; SIGKILL still ends everything
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Terminated` (in the main thread; elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def parent_death_signal() -> Callable[[], None] | None:
    """A ``preexec_fn`` that makes Linux SIGKILL the child when this process ends; ``None`` without ``prctl``.

    The kernel sends the signal when the *thread* that started the child
    ends, so children must be started from a thread that lives as long as
    the script (its main thread).  The child also checks that its parent is
    still the one that forked it, in case that ended before ``prctl`` ran.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def die_with_parent() -> None:
        if prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
        if os.getppid() != parent:
            os.kill(os.getpid(), signal.SIGKILL)

    return die_with_parent


class ChildProcesses:
    """Starts the script's children so that none outlives it, even when it is killed outright.

    On Linux each child asks the kernel for SIGKILL when the script ends
    (:func:`parent_death_signal`).  Elsewhere a small watchdog process holds
    a pipe from the script and the list of children that have not been
    waited for; when the pipe closes -- the script has ended, however -- it
    kills the children still listed.  :meth:`close` ends the watchdog.
    """

    def __init__(self) -> None:
        self._preexec = parent_death_signal()
        self._watchdog: subprocess.Popen | None = None

    def start(self, command: list[str], **kwargs: Any) -> subprocess.Popen:
        """``subprocess.Popen(command, **kwargs)``, bound to this process's life."""
        if self._preexec is not None:
            return subprocess.Popen(command, preexec_fn=self._preexec, **kwargs)
        if self._watchdog is None:
            self._watchdog = subprocess.Popen(
                [sys.executable, "-c", WATCHDOG_SOURCE], stdin=subprocess.PIPE, text=True, bufsize=1
            )
        process = subprocess.Popen(command, **kwargs)
        self._tell(f"+{process.pid}")
        return process

    def wait(self, process: subprocess.Popen) -> int:
        """Wait for ``process`` and strike it off the watchdog's list; its exit status."""
        code = process.wait()
        self.waited(process, code)
        return code

    def waited(self, process: subprocess.Popen, code: int | None) -> int | None:
        """Strike ``process`` off the watchdog's list once ``code`` (from ``poll``) says it has ended."""
        if code is not None and self._watchdog is not None:
            self._tell(f"-{process.pid}")
        return code

    def _tell(self, line: str) -> None:
        assert self._watchdog is not None and self._watchdog.stdin is not None
        self._watchdog.stdin.write(line + "\n")
        self._watchdog.stdin.flush()

    def close(self) -> None:
        """End the watchdog (the children still listed, if any, are killed)."""
        if self._watchdog is not None:
            if self._watchdog.stdin is not None:
                self._watchdog.stdin.close()
            self._watchdog.wait()
            self._watchdog = None

    def __enter__(self) -> ChildProcesses:
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()


def interrupt_and_wait(
    children: ChildProcesses, processes: list[subprocess.Popen], interrupt: KeyboardInterrupt
) -> list[int]:
    """After Ctrl-C or SIGTERM: the exit status of each process once it has saved its work and ended.

    Ctrl-C reaches the children from the terminal already; after SIGTERM
    (:class:`Terminated`) each gets one SIGINT here, the same interrupt.
    """
    if isinstance(interrupt, Terminated):
        for process in processes:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
    return [children.wait(process) for process in processes]


@dataclass
class Job:
    """One (grid name, seed[, backend]) run of the comparison and the command that trains it (``[]``: kept as it is)."""

    algo: str
    seed: int
    run_dir: Path
    command: list[str]
    backend: str | None = None

    @property
    def name(self) -> str:
        """How messages name the run: ``ppo seed 0``, with ``--backends`` ``ppo seed 0 (pymunk)``."""
        return f"{self.algo} seed {self.seed}" + (f" ({self.backend})" if self.backend else "")

    @property
    def log_name(self) -> str:
        """The stem of the run's log file: ``ppo_seed0``, with ``--backends`` ``pymunk_ppo_seed0``."""
        return (f"{self.backend}_" if self.backend else "") + f"{self.algo}_seed{self.seed}"

    def record(self, **fields: Any) -> dict[str, Any]:
        """The run's entry of ``compare.json``'s ``runs``, with ``fields``."""
        entry = {"algo": self.algo, "seed": self.seed, "run_dir": str(self.run_dir)}
        return {**entry, **({"backend": self.backend} if self.backend else {}), **fields}


def train_all(
    jobs: list[Job],
    parallel: int,
    log_dir: Path,
    log: dict,
    poll: float = 0.5,
    children: ChildProcesses | None = None,
) -> int:
    """Run the jobs' training commands, ``parallel`` at a time, in order; 0, or the first failure's status.

    With ``parallel`` 1 the runs print to the console; otherwise each writes to
    ``log_dir/<algo>_seed<seed>.log``.  After a failure no further run starts,
    and the running ones are waited for.  On Ctrl-C every run gets the
    interrupt (it saves a checkpoint, so ``--resume`` or a rerun continues)
    and is waited for; the status is then 130 (after SIGTERM, with
    :class:`Terminated` raised, 143).  Each finished run is listed in
    ``log["runs"]``, in the jobs' order, with its wall time.  The runs are
    started by ``children`` (a new :class:`ChildProcesses` when ``None``).
    """
    if children is None:
        with ChildProcesses() as own:
            return train_all(jobs, parallel, log_dir, log, poll, own)
    pending = list(enumerate(jobs))
    running: dict[subprocess.Popen, tuple[int, float, Any]] = {}
    seconds: dict[int, float] = {}
    failure = 0

    def finish(process: subprocess.Popen, code: int) -> None:
        nonlocal failure
        index, started, output = running.pop(process)
        if output is not None:
            output.close()
        job = jobs[index]
        if code == 0:
            seconds[index] = time.perf_counter() - started
            return
        failure = failure or code
        if code == 130:
            print(f"{PROG}: training {job.name} interrupted; run the same command to resume it")
        else:
            print(f"{PROG}: error: training {job.name} failed ({code})", file=sys.stderr)

    try:
        while running or (pending and not failure):
            while pending and not failure and len(running) < parallel:
                index, job = pending.pop(0)
                if not job.command:
                    print(f"{job.name}: finished run kept ({job.run_dir})")
                    seconds[index] = 0.0
                    continue
                output, where = None, ""
                if parallel > 1:
                    log_dir.mkdir(parents=True, exist_ok=True)
                    path = log_dir / f"{job.log_name}.log"
                    output, where = open(path, "a"), f" (output in {path})"
                print(f"training {job.name}: {shlex.join(job.command[1:])}{where}", flush=True)
                process = children.start(job.command, stdout=output, stderr=subprocess.STDOUT if output else None)
                running[process] = (index, time.perf_counter(), output)
            for process in list(running):
                code = children.waited(process, process.poll())
                if code is not None:
                    finish(process, code)
            if running:
                time.sleep(poll)
    except KeyboardInterrupt as interrupt:
        processes = list(running)
        for process, code in zip(processes, interrupt_and_wait(children, processes, interrupt)):
            finish(process, code)
        failure = TERMINATED_STATUS if isinstance(interrupt, Terminated) else 130
    finally:
        log["runs"] = [job.record(seconds=seconds[index]) for index, job in enumerate(jobs) if index in seconds]
    return failure


def collect_results(
    eval_dir: Path,
    run_dirs: list[Path],
    sampled: Sequence[Path] = (),
    names: dict[Path, str] | None = None,
    backend: str | None = None,
) -> list[dict]:
    """One row per run directory: its algorithm, seed, steps, last session's steps/s and success [95 % CI].

    ``actions`` is ``"mode"`` (deterministic actions); each run of
    ``sampled`` has a second row, ``"sampled"``, for its score with sampled
    actions.  A row's ``algo`` is the run's grid name from ``names`` (a
    :data:`VARIANTS` name), else the algorithm it trained; ``backend``, when
    given, is added to every row.

    Raises
    ------
    ValueError
        If ``eval_dir`` holds no evaluation or no results for one of ``run_dirs``.
    """
    from mobman.eval.results import ResultsFolder
    from mobman.eval.storage import read_json

    folder = ResultsFolder(eval_dir)
    state = folder.load()
    summary = read_json(folder.summary_file)
    labels = {
        (Path(spec.source).resolve(), "sampled" if spec.params.get("sample_actions") else "mode"): label
        for label, spec in state.policies.items()
        if spec.kind == "sb3"
    }
    rows = []
    both = {Path(d).resolve() for d in sampled}
    for run_dir, actions in [
        (d, a) for d in run_dirs for a in (("mode", "sampled") if Path(d).resolve() in both else ("mode",))
    ]:
        label = labels.get((Path(run_dir).resolve(), actions))
        if label is None or label not in summary["policies"]:
            which = " with sampled actions" if actions == "sampled" else ""
            raise ValueError(f"{eval_dir} holds no results for the run {str(run_dir)!r}{which}")
        info = read_run_info(run_dir)
        rate = summary["policies"][label]["success_rate"]
        rows.append(
            {
                **({"backend": backend} if backend else {}),
                "algo": (names or {}).get(Path(run_dir), info["algo"]),
                "seed": info["seed"],
                "actions": actions,
                "label": label,
                "steps": int(info["num_timesteps"]),
                "requested_steps": int(info["n_timesteps"]),
                "steps_per_second": info.get("last_session_steps_per_second"),
                "training_seconds": info.get("training_seconds"),
                "success": rate["value"],
                "ci_low": rate["ci_low"],
                "ci_high": rate["ci_high"],
            }
        )
    return rows


def target_verdicts(rows: list[dict]) -> list[dict]:
    """Per algorithm, kind of actions and backend: seeds, mean success, and the seeds meeting :data:`TARGETS`.

    A seed meets the target when its success rate reaches it and the run was
    asked for no more steps than the budget (SB3 may finish its last rollout
    a little past the request); ``shortfall`` is how many percentage points
    the mean over seeds misses it by (0 when met), ``None`` for an algorithm
    without a target or with a run asked for more steps.
    """

    def key(row: dict) -> tuple:
        return row.get("backend"), row["algo"], row.get("actions", "mode")

    verdicts = []
    for backend, algo, actions in dict.fromkeys(key(row) for row in rows):
        own = [row for row in rows if key(row) == (backend, algo, actions)]
        mean = sum(row["success"] for row in own) / len(own)
        verdict = {
            **({"backend": backend} if backend else {}),
            "algo": algo,
            "actions": actions,
            "seeds": len(own),
            "mean_success": mean,
            "target": None,
            "met": None,
            "shortfall": None,
        }
        if algo in TARGETS:
            rate, budget = TARGETS[algo]
            within = [row["requested_steps"] <= budget for row in own]
            met = sum(1 for row, ok in zip(own, within) if ok and row["success"] >= rate)
            shortfall = round(100.0 * max(0.0, rate - mean), 1) if all(within) else None
            verdict.update(target={"success": rate, "steps": budget}, met=met, shortfall=shortfall)
        verdicts.append(verdict)
    return verdicts


def format_results(rows: list[dict], verdicts: list[dict], sessions: Sequence[dict] = ()) -> str:
    """The per-run and per-algorithm tables as text (a backend column with ``--backends``), then the
    sessions' wall time (:func:`format_sessions`) where there are any."""
    width = max([6, *(len(row["algo"]) for row in rows)])
    backends = any("backend" in row for row in rows)
    lead = f"{'backend':<10} " if backends else ""
    lines = [f"{lead}{'algo':<{width}} {'seed':>4} {'actions':<8} {'steps':>10} {'steps/s':>8}  success [95 % CI]"]
    for row in rows:
        rate = "-" if row["steps_per_second"] is None else f"{row['steps_per_second']:,.0f}"
        lead = f"{row.get('backend', '-'):<10} " if backends else ""
        lines.append(
            f"{lead}{row['algo']:<{width}} {row['seed']:>4} {row.get('actions', 'mode'):<8} {row['steps']:>10,} "
            f"{rate:>8}  {row['success']:.3f} [{row['ci_low']:.3f}, {row['ci_high']:.3f}]"
        )
    for verdict in verdicts:
        name = verdict["algo"] + (" (sampled actions)" if verdict.get("actions") == "sampled" else "")
        if verdict.get("backend"):
            name = f"{verdict['backend']}: {name}"
        text = f"{name}: mean success {verdict['mean_success']:.3f} over {verdict['seeds']} seed(s)"
        target = verdict["target"]
        if target is not None:
            text += f"; target {target['success']:.0%} within {target['steps']:,} steps: met by {verdict['met']}"
            if verdict["shortfall"] is None:
                text += ", not comparable (a run was asked for more steps than the budget)"
            elif verdict["shortfall"] > 0:
                text += f", mean short by {verdict['shortfall']:.1f} points"
            else:
                text += ", met by the mean"
        lines.append(text)
    per_run = {(row.get("backend"), row["algo"], row["seed"]): row.get("training_seconds") for row in rows}
    timed = [seconds for seconds in per_run.values() if seconds is not None]
    if timed:
        total = sum(timed)
        untimed = len(per_run) - len(timed)
        lines.append(
            f"training wall time: {total:,.0f} s ({total / 3600:.2f} h) over {len(timed)} runs, every session of "
            "each run, whichever command trained it"
            + (f" ({untimed} more trained before run.json kept its time)" if untimed else "")
        )
    if sessions:
        lines.append(format_sessions(sessions))
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--algos",
        nargs="+",
        default=["ppo", "sac", "td3", "tqc"],
        help=f"algorithms, and variants: {', '.join(VARIANTS)} (ppo sac td3 tqc)",
    )
    parser.add_argument(
        "--framework",
        nargs="+",
        metavar="[ALGO=]FRAMEWORK",
        help="mobman-train --framework for every run (jax), or per algorithm (ppo=torch); default torch",
    )
    parser.add_argument(
        "--conf-file",
        nargs="+",
        metavar="[ALGO=]FILE",
        help="mobman-train --conf-file for every run, or per algorithm (ppo=training/hyperparams/ppo_many_envs.yml)",
    )
    parser.add_argument(
        "--backends",
        nargs="+",
        metavar="BACKEND",
        help="train and score the grid once per backend (kinematic pymunk), into OUT/runs/BACKEND and OUT/eval/BACKEND",
    )
    parser.add_argument("--seeds", type=positive_int, default=3, help="seeds per algorithm: 0 .. N-1 (3)")
    parser.add_argument(
        "--timesteps",
        nargs="+",
        metavar="[ALGO=]N",
        help="steps per run, for every run or per algorithm (ppo=2000000); default: n_timesteps of each YAML",
    )
    parser.add_argument("--env", default="mobman/Reach3R-v0")
    parser.add_argument("--env-kwargs", nargs="+", metavar="KEY=VALUE", help="for training and evaluation")
    parser.add_argument(
        "--train-env-kwargs",
        nargs="+",
        metavar="[ALGO:]KEY=VALUE",
        help="env keywords for training only, for every run or per algorithm (ppo:success_bonus=50 "
        f"sac:goal_features=True): {', '.join(TRAIN_ONLY_KEYS)}; the evaluation keeps --env-kwargs",
    )
    parser.add_argument("--n-envs", type=positive_int, help="override n_envs of the YAML")
    parser.add_argument(
        "--parallel", type=positive_int, default=1, help="runs trained at once, each with one torch thread (1)"
    )
    parser.add_argument("--eval-freq", type=non_negative_int, help="mobman-train --eval-freq")
    parser.add_argument("--save-freq", type=non_negative_int, help="mobman-train --save-freq")
    parser.add_argument(
        "--hyperparams", nargs="+", metavar="KEY=VALUE", help="mobman-train --hyperparams, for every algorithm's runs"
    )
    parser.add_argument("--vec-env", choices=VEC_ENVS, help="mobman-train --vec-env")
    parser.add_argument("--controllers", nargs="*", default=["hybrid", "pinv"], help="controllers scored beside")
    parser.add_argument("--episodes", type=positive_int, default=100, help="evaluation episodes (100)")
    parser.add_argument("--eval-seed", type=non_negative_int, default=0, help="suite seed of mobman-eval (0)")
    parser.add_argument("--out", default="results/compare")
    parser.add_argument(
        "--batch-models",
        action="store_true",
        help="mobman-eval --batch-models: the runs stepped as batches, mode and sampled (for thousands of starts)",
    )
    parser.add_argument("--no-report", action="store_true", help="mobman-eval --no-report: the results only")
    parser.add_argument("--no-animation", action="store_true", help="mobman-eval --no-animation")
    parser.add_argument("--no-progress-bar", action="store_true")
    parser.add_argument("--no-train", action="store_true", help="score and tabulate finished runs only; train nothing")
    parser.add_argument(
        "--stochastic", action="store_true", help="also score every run with sampled actions (mobman-eval --stochastic)"
    )
    cluster = parser.add_argument_group('Ray cluster (pip install "mobman[cluster]")')
    cluster.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="train the runs as tasks on the Ray cluster at ADDRESS (HOST:PORT, ray://HOST:PORT or auto, as "
        "ray.init takes it; 'local' starts Ray on this machine) and evaluate there too",
    )
    cluster.add_argument(
        "--storage",
        metavar="ROOT",
        help="folder of the run directories (ROOT/runs) and their logs (ROOT/logs), which every node mounts at the "
        "same path (default: --out)",
    )
    cluster.add_argument(
        "--cpus-per-run",
        type=positive_int,
        help="CPUs each run's task asks for (default 1; n_envs with --vec-env subproc)",
    )
    cluster.add_argument(
        "--retries", type=non_negative_int, default=3, help="times a run is retried after its node died (3)"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status.  SIGTERM stops it as Ctrl-C does (:func:`sigterm_as_interrupt`)."""
    try:
        with sigterm_as_interrupt():
            return _main(argv)
    except Terminated:
        return TERMINATED_STATUS


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.ray is None and args.cpus_per_run is not None:
        parser.error("--cpus-per-run needs --ray")
    if args.ray is not None and args.parallel != 1:
        parser.error("--parallel is for runs on this machine; with --ray the cluster's CPUs set how many train at once")
    try:
        algorithms = check_grid(args)
        from mobman.training.cluster import run_cpus, storage_root  # imports nothing of Ray

        # the same path on every node: absolute for a cluster
        root = storage_root(args.storage or args.out, absolute=args.ray is not None)
        if args.ray is not None:
            frameworks = per_algorithm(args.framework, "--framework", algorithms)
            conf_files = per_algorithm(args.conf_file, "--conf-file", algorithms)
            cpus = {
                algo: run_cpus(base_algorithm(algo), args, frameworks.get(algo), conf_files.get(algo))
                for algo in algorithms
            }
    except ValueError as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    out = Path(args.out)
    log: dict = {"command": command_line(argv if argv is not None else sys.argv[1:]), "runs": []}
    try:
        previous = read_sessions(out)
    except ValueError as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    if args.ray is None:
        runs_folder(root).mkdir(parents=True, exist_ok=True)
        try:
            jobs = grid_jobs(algorithms, root, args)
        except ValueError as error:
            print(f"{PROG}: error: {error}", file=sys.stderr)
            return 2
        session = Session(log, previous)
        status: int | None = None
        try:
            session.start(out, log)
            with ChildProcesses() as children:
                status = train_all(jobs, args.parallel, root / "logs", log, children=children)
                session.trained()
                if status == 0:
                    status = _evaluate_all(jobs, out, log, args, children, session)
                return status
        except BaseException as error:
            status = exit_status(error)
            raise
        finally:
            end_session(out, log, session, status)
    from mobman.eval.cluster import ray_connection
    from mobman.training.cluster import RayTrainer, check_cluster

    cluster_session: Session | None = None
    status = None
    try:
        try:
            # ray.init installs a SIGTERM handler that aborts the driver: ours goes back on top of it
            with ray_connection(args.ray) as ray, sigterm_as_interrupt():
                # everything is checked before the first run starts: the address (ray_connection), storage, CPUs
                check_cluster(ray, root, cpus, args.ray)
                runs_folder(root).mkdir(parents=True, exist_ok=True)
                jobs = grid_jobs(algorithms, root, args)
                cluster_session = Session(log, previous)
                cluster_session.start(out, log)
                status = RayTrainer(ray, args, cpus, retries=args.retries)(jobs, root / "logs", log)
                cluster_session.trained()
        except (ValueError, RuntimeError) as error:
            print(f"{PROG}: error: {error}", file=sys.stderr)
            status = 2
            return status
        if status == 0:
            with ChildProcesses() as children:
                status = _evaluate_all(jobs, out, log, args, children, cluster_session)
        return status
    except BaseException as error:
        status = exit_status(error)
        raise
    finally:
        if cluster_session is not None:
            end_session(out, log, cluster_session, status)


def command_line(argv: Sequence[str]) -> str:
    """The shell line of this command with ``argv``, as ``compare.json`` stores it (``PROG`` left as words)."""
    return " ".join([PROG, shlex.join(argv)]) if argv else PROG


#: File of a comparison folder that holds its runs, results and sessions.
COMPARE_FILE = "compare.json"


def read_sessions(out: Path) -> list[dict]:
    """The sessions that earlier commands recorded in ``OUT/compare.json`` (none without the file).

    Raises
    ------
    ValueError
        Naming the file, when it cannot be read or its ``sessions`` are not a list of records with their
        wall time: the command then stops before it trains anything, and the file stays as it is.
    """
    import json

    path = out / COMPARE_FILE
    if not path.exists():
        return []
    try:
        sessions = json.loads(path.read_text()).get("sessions", [])
        if not isinstance(sessions, list):
            raise ValueError("'sessions' is not a list")
        for entry in sessions:
            float(entry["seconds"])
    except (OSError, ValueError, TypeError, KeyError, AttributeError) as error:
        raise ValueError(f"{path} is damaged ({error}); move it away to start the folder's record afresh") from None
    return sessions


class Session:
    """This command's entry in ``OUT/compare.json``'s ``sessions``: when it started, how long it ran, how it ended.

    ``record`` is appended to the earlier sessions in ``log`` at once and
    updated in place, so each write of ``compare.json`` holds it as it stands;
    ``training_seconds`` is the wall time until the last run ended (or the
    command was stopped), ``scoring_seconds`` the rest, and ``status`` the exit
    status (``None`` while it runs; 130 after Ctrl-C, 143 after SIGTERM, 1 after
    an error).
    """

    def __init__(self, log: dict, previous: list[dict]) -> None:
        from datetime import datetime, timezone

        self.began = time.perf_counter()
        self.record: dict[str, Any] = {
            "command": log["command"],
            "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "seconds": 0.0,
            "training_seconds": None,
            "scoring_seconds": None,
            "status": None,
        }
        log["sessions"] = [*previous, self.record]

    def start(self, out: Path, log: dict) -> None:
        """Store the record as the session starts: a session killed outright (SIGKILL) keeps ``status`` ``None``."""
        store_sessions(out, log)

    def trained(self) -> None:
        """The runs are done: what follows is scoring."""
        self.record["training_seconds"] = round(time.perf_counter() - self.began, 1)

    def update(self, status: int | None = None) -> None:
        """The wall time so far, split into training and scoring, and the exit status when given."""
        seconds = round(time.perf_counter() - self.began, 1)
        training = self.record["training_seconds"]
        self.record.update(seconds=seconds, status=status)
        self.record.update(
            training_seconds=seconds if training is None else training,
            scoring_seconds=None if training is None else round(seconds - training, 1),
        )


def exit_status(error: BaseException) -> int:
    """The status a session stopped by ``error`` is recorded with: 143 after SIGTERM, 130 after Ctrl-C, else 1."""
    if isinstance(error, Terminated):
        return TERMINATED_STATUS
    return 130 if isinstance(error, KeyboardInterrupt) else 1


def store_sessions(out: Path, log: dict, whole: bool = False) -> None:
    """Write the sessions of ``log`` into ``OUT/compare.json``, atomically.

    ``whole`` writes the whole log (a finished session); otherwise only the
    sessions change in the file as it stands, so an earlier session's results
    stay until a session that finishes replaces them (the log itself where
    there is no readable file).
    """
    import json

    path = out / COMPARE_FILE
    stored = log
    if not whole and path.exists():
        with contextlib.suppress(OSError, ValueError):
            stored = {**json.loads(path.read_text()), "sessions": log["sessions"]}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, stored)


def end_session(out: Path, log: dict, session: Session, status: int | None) -> None:
    """Record how the session ended in ``OUT/compare.json``."""
    session.update(status)
    store_sessions(out, log, whole=status == 0)


def format_sessions(sessions: Sequence[dict]) -> str:
    """The line of the table that adds up a folder's sessions: the whole comparison's wall time."""
    total = sum(float(entry["seconds"]) for entry in sessions)
    training = sum(float(entry.get("training_seconds") or 0.0) for entry in sessions)
    scoring = sum(float(entry.get("scoring_seconds") or 0.0) for entry in sessions)
    stopped = sum(1 for entry in sessions if entry.get("status") not in (0, None))
    killed = sum(1 for entry in sessions if entry.get("status") is None)
    count = f"{len(sessions)} session{'s' if len(sessions) != 1 else ''}"
    unknown = "its time unknown" if killed == 1 else "their time unknown"
    notes = [f"{stopped} stopped"] * bool(stopped) + [f"{killed} killed outright, {unknown}"] * bool(killed)
    if notes:
        count += f" ({', '.join(notes)})"
    return (
        f"command wall time: {total:,.0f} s ({total / 3600:.2f} h) over {count}: "
        f"training {training:,.0f} s, scoring {scoring:,.0f} s"
    )


def check_grid(args: argparse.Namespace) -> list[str]:
    """The grid names of ``--algos``, after checking every option a run takes; raises ``ValueError`` naming the bad one.

    The algorithms (in their framework), the env id and its keywords, the
    backends, the per-algorithm ``--framework`` and ``--conf-file`` and the
    ``--hyperparams`` every algorithm's file must accept are checked before
    any run starts.
    """
    from mobman.envs.mobile_manipulator import BACKENDS
    from mobman.training.hyperparams import load_hyperparams

    names = [name if name in VARIANTS else name.lower() for name in args.algos]
    if len(set(names)) < len(names):
        raise ValueError(f"--algos names an algorithm twice: {' '.join(args.algos)}")
    frameworks = per_algorithm(args.framework, "--framework", names)
    for name, steps in per_algorithm(args.timesteps, "--timesteps", names).items():
        try:
            positive_int(steps)
        except argparse.ArgumentTypeError as error:
            raise ValueError(f"--timesteps ({name}): {error}") from None
    conf_files = per_algorithm(args.conf_file, "--conf-file", names)
    resolve_env_id(args.env)
    env_kwargs = parse_assignments(args.env_kwargs, "--env-kwargs")
    check_training_env_kwargs(args.train_env_kwargs, names)
    for backend in args.backends or ():
        if backend not in BACKENDS:
            raise ValueError(f"--backends: unknown backend {backend!r}; the envs have {', '.join(BACKENDS)}")
    if args.backends and "backend" in env_kwargs:
        raise ValueError("--backends and --env-kwargs backend=... both choose the backend: give one")
    overrides = parse_assignments(args.hyperparams, "--hyperparams")
    for name in names:  # each run's algorithm and hyper-parameter file, named before any run starts
        algorithm = get_algorithm(base_algorithm(name), frameworks.get(name, DEFAULT_FRAMEWORK))
        load_hyperparams(algorithm, args.env, overrides, path=conf_files.get(name))
    return names


def grid_jobs(algorithms: list[str], root: Path, args: argparse.Namespace) -> list[Job]:
    """The (grid name, seed) runs in ``root/runs`` (per backend in ``root/runs/<backend>``), each with its command."""
    jobs: list[Job] = []
    for backend in args.backends or [None]:
        for algo in algorithms:
            for seed in range(args.seeds):
                run_dir = runs_folder(root, backend) / f"{algo}_seed{seed}"
                # --no-train scores finished runs as they are, on the grid's env
                command = train_command(algo, seed, run_dir, args, backend, check=not args.no_train)
                job = Job(algo, seed, run_dir, command, backend)
                if args.no_train and command:
                    print(f"{job.name}: not trained or not finished, left out ({run_dir})")
                    continue
                jobs.append(job)
    return jobs


def _evaluate_all(
    jobs: list[Job], out: Path, log: dict, args: argparse.Namespace, children: ChildProcesses, session: Session
) -> int:
    """Score each backend's runs (one ``mobman-eval`` each, into ``OUT/eval[/<backend>]``), then tabulate them all."""
    rows: list[dict] = []
    for backend in args.backends or [None]:
        own = [job for job in jobs if job.backend == backend]
        code = _evaluate(own, backend, out, log, args, children, rows)
        if code != 0:
            return code
    verdicts = target_verdicts(rows)
    log.update(results=rows, targets=verdicts)
    session.update(0)
    atomic_write_json(out / COMPARE_FILE, log)
    print(format_results(rows, verdicts, log["sessions"]))
    return 0


def _evaluate(
    jobs: list[Job],
    backend: str | None,
    out: Path,
    log: dict,
    args: argparse.Namespace,
    children: ChildProcesses,
    rows: list[dict],
) -> int:
    """Score one backend's runs and the controllers with one ``mobman-eval`` child; their rows go to ``rows``."""
    run_dirs = [job.run_dir for job in jobs]
    eval_dir = eval_folder(out, backend)
    sampled = [run_dir for run_dir in run_dirs if wants_sampled(run_dir, args)]
    command = evaluation_command(run_dirs, sampled, eval_dir, args, backend)
    print(f"evaluating: {shlex.join(command)}", flush=True)
    if backend:
        log.setdefault("eval_commands", {})[backend] = command
    else:
        log["eval_command"] = command
    atomic_write_json(out / COMPARE_FILE, log)
    began = time.perf_counter()
    process = children.start(command)
    try:
        code = children.wait(process)
    except KeyboardInterrupt as interrupt:
        interrupt_and_wait(children, [process], interrupt)
        print(f"{PROG}: evaluation interrupted; run the same command to resume it", file=sys.stderr)
        return TERMINATED_STATUS if isinstance(interrupt, Terminated) else 130
    if code != 0:
        print(f"{PROG}: error: mobman-eval failed (status {code})", file=sys.stderr)
        return code
    seconds = time.perf_counter() - began
    if backend:
        log.setdefault("eval_seconds", {})[backend] = seconds
    else:
        log["eval_seconds"] = seconds
    names = {job.run_dir: job.algo for job in jobs}
    rows += collect_results(eval_dir, run_dirs, sampled=sampled, names=names, backend=backend)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
