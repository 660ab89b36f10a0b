"""The episode loop, the worker processes and resumable runs into a results folder.

:func:`run_episode` plays one policy from one initial condition and returns its
:class:`~mobman.eval.records.EpisodeRecord`.  :func:`evaluate` runs every
(policy, episode) pair of a suite that a results folder does not hold yet, in
``workers`` processes (forked, or spawned where torch or JAX is loaded), appends one
line per finished episode to ``episodes.jsonl`` and finally writes
``summary.json``.

Where the env id registers a native vector env and the policy takes batches
(:func:`~mobman.eval.policies.predicts_batches`), each process steps up to
``batch_size`` episodes of one policy as one batch
(:func:`mobman.eval.batched.run_batch`); the records are those of
:func:`run_episode` but for ``us_per_action``, which is then a batch's CPU
time per action.  Traced episodes, other policies and other ids run one
episode at a time, as does ``batch_size=1``.

The results folder (its layout, lock and log) is
:class:`mobman.eval.results.ResultsFolder`.  Re-running a command skips the
episodes already in the log, so an interrupted run resumes where it stopped;
a larger ``episodes`` extends the suite (its first conditions do not change).
One process writes a folder at a time: :func:`evaluate`,
:func:`~mobman.eval.summary.write_summary` and ``mobman-eval repair`` hold its
lock, and a second writer is refused before it writes anything.
Worker processes end with the process that started them, however it ends.
"""

from __future__ import annotations

import atexit
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mobman.envs.ids import make_env
from mobman.eval.machine import available_cores, package_versions
from mobman.eval.metrics import MetricContext, episode_metrics
from mobman.eval.policies import (
    PolicySpec,
    batch_describer,
    build_policy,
    describer,
    predicts_batches,
    spec_predicts_batches,
)
from mobman.eval.records import EpisodeRecord, EpisodeRecorder
from mobman.eval.results import ResultsConflictError, ResultsFolder
from mobman.eval.storage import write_json
from mobman.eval.suite import InitialCondition, canonical_env_kwargs
from mobman.eval.summary import write_run_summary

#: Episodes of one policy that one process steps as one batch, unless told otherwise.
DEFAULT_BATCH_SIZE = 1024


def run_episode(
    env: Any,
    policy: Any,
    condition: InitialCondition,
    trace: bool = False,
    describe: Callable | None = None,
) -> EpisodeRecord:
    """Play ``policy`` in ``env`` from ``condition`` until termination or truncation.

    Parameters
    ----------
    env:
        A ``gym.make`` env (its time limit ends the episode).
    policy:
        Anything with SB3's ``predict``; ``describe(state)`` is used for modes.
    condition:
        The start, replayed exactly through ``reset(seed=..., options=...)``.
    trace:
        Keep platform pose and ``q`` of every state (and, for path
        following, the placed path of the episode).
    describe:
        Override of ``policy.describe`` (``None``: look it up).
    """
    describe = describe if describe is not None else describer(policy)
    observation, info = env.reset(seed=condition.seed, options=condition.reset_options())
    path = None
    if trace:
        # the placed path of a path-following episode, for the plots
        render_state = getattr(env.unwrapped, "render_state", None)
        path = render_state().get("path") if callable(render_state) else None
    recorder = EpisodeRecorder(trace=trace, path=path)
    recorder.observe(info)
    state = None
    start, running = np.array([True]), np.array([False])
    episode_start = start
    # CPU time, not wall time: time the process spends descheduled (other
    # workers, other programs on the cores) is not the policy's cost
    clock = time.process_time_ns
    predict, step, observe, act = policy.predict, env.step, recorder.observe, recorder.act
    while True:
        began = clock()
        action, state = predict(observation, state=state, episode_start=episode_start, deterministic=True)
        elapsed = clock() - began
        episode_start = running
        act(action, describe(state)[0] if describe is not None else None, elapsed)
        observation, _, terminated, truncated, info = step(action)
        observe(info)
        if terminated or truncated:
            return recorder.finish(terminated, truncated)


# ---------------------------------------------------------------- workers
_WORKER: dict[str, Any] = {}


def _init_worker(
    env_id: str,
    env_kwargs: dict,
    specs: list[dict],
    conditions: list[dict],
    ignore_interrupt: bool,
    parent: int | None = None,
    batch_size: int = 1,
) -> None:
    if parent is not None:
        _end_with_parent(parent)
        # A pool worker's envs live until the process ends.  A spawned one ends through the interpreter's
        # shutdown, which frees what is left after the modules are gone (pymunk's Spaces then report
        # "Exception ignored ... spacefree" by the hundred): close them first, as the in-process path does.
        atexit.register(_close_worker)
    if ignore_interrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    env = make_env(env_id, env_kwargs)
    _WORKER.clear()
    _WORKER.update(
        env=env,
        env_id=env_id,
        env_kwargs=env_kwargs,
        batch_size=int(batch_size),
        vector_envs={},
        context=MetricContext.from_env(env),
        specs={s["label"]: PolicySpec.from_json(s) for s in specs},
        policies={},
        conditions={c["index"]: InitialCondition.from_json(c) for c in conditions},
    )


#: How often a worker checks that its parent process is still alive [s].
PARENT_POLL_INTERVAL = 0.5
#: ``prctl`` option that delivers a signal to a process when its parent ends (Linux).
_PR_SET_PDEATHSIG = 1


def _end_with_parent(parent: int) -> None:
    """Make this worker process end when ``parent`` ends, however it ends (``SIGKILL`` included).

    A worker outliving a killed ``mobman-eval`` would run its chunk of
    episodes to the end for nobody, and keep the multiprocessing resource
    tracker alive (every spawned worker holds the tracker's pipe, and the
    tracker exits only when the last holder closes it).  On Linux the kernel
    sends ``SIGKILL`` when the parent goes (``prctl(PR_SET_PDEATHSIG)``; it
    fires when the thread that started the worker ends, which is the thread
    that runs :func:`execute`).  Everywhere, a daemon thread also ends the
    worker within :data:`PARENT_POLL_INTERVAL` once ``os.getppid()`` stops
    being ``parent``; checking it once here also catches a parent that ended
    before the ``prctl``.
    """
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # no libc prctl: the thread below still watches
            pass
    if os.getppid() != parent:
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), name="mobman-watch-parent", daemon=True).start()


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_INTERVAL)
    os._exit(1)


def _worker_policy(label: str):
    policies = _WORKER["policies"]
    if label not in policies:
        policies[label] = build_policy(_WORKER["specs"][label], _WORKER["env"])
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(1)
    return policies[label]


def _run_chunk(tasks: list[tuple[str, int, bool]]) -> list[tuple[str, int, dict, dict | None]]:
    return list(_iter_chunk(tasks))


def _iter_chunk(tasks: list[tuple[str, int, bool]]) -> Iterable[tuple[str, int, dict, dict | None]]:
    """``(label, episode, metrics, trace)`` of every task, policy by policy, each in the order of ``tasks``.

    The untraced episodes of a policy that takes batches run as one batch on
    the id's vector env (when the worker has a batch size above 1); the rest
    run one at a time, in turn with the batch.  A batch's episodes that end
    before an earlier one are held until it ends, so the order does not
    depend on how the episodes run (``tasks`` lists policy after policy, so
    it is the order of ``tasks``).
    """
    env, context, conditions = _WORKER["env"], _WORKER["context"], _WORKER["conditions"]
    by_label: dict[str, list[tuple[int, bool]]] = {}
    for label, index, traced in tasks:
        by_label.setdefault(label, []).append((index, traced))
    for label, episodes in by_label.items():
        policy = _worker_policy(label)
        batch = [index for index, traced in episodes if not traced] if _batches(policy) else []
        if len(batch) < 2:
            batch = []
        stream = None
        if batch:
            from mobman.eval import batched

            vector_env = _worker_vector_env(min(_WORKER["batch_size"], len(batch)))
            starts = [conditions[index] for index in batch]
            stream = batched.in_order(batched.run_batch(vector_env, policy, starts, batch_describer(policy)), starts)
        for index, traced in episodes:
            if stream is not None and not traced:
                _, record = next(stream)
            else:
                record = run_episode(env, policy, conditions[index], trace=traced)
            yield label, index, episode_metrics(record, context), record.trace() if traced else None


def _batches(policy: Any) -> bool:
    """Whether this worker steps ``policy`` as a batch: a batch size above 1, a vector env and a batched policy."""
    if _WORKER["batch_size"] <= 1:
        return False
    if "has_vector_env" not in _WORKER:
        from mobman.eval.batched import vector_entry_point

        _WORKER["has_vector_env"] = vector_entry_point(_WORKER["env_id"]) is not None
    return _WORKER["has_vector_env"] and predicts_batches(policy)


def _worker_vector_env(num_envs: int):
    """The worker's vector env with ``num_envs`` rows (built once per size)."""
    from mobman.eval.batched import make_vector_env

    vector_envs = _WORKER["vector_envs"]
    if num_envs not in vector_envs:
        vector_envs[num_envs] = make_vector_env(_WORKER["env_id"], _WORKER["env_kwargs"], num_envs)
    return vector_envs[num_envs]


def _close_worker() -> None:
    if not _WORKER:
        return
    _WORKER["env"].close()
    for vector_env in _WORKER["vector_envs"].values():
        vector_env.close()
    _WORKER.clear()


#: Modules whose threads or device state a forked process cannot inherit safely; with one of them
#: imported, workers are spawned (a fresh interpreter each).
FORK_UNSAFE_MODULES = ("torch", "jax", "tensorflow", "ray")


#: Environment variable that chooses the workers' start method (``fork`` or ``spawn``) instead of :func:`start_method`.
START_METHOD_VARIABLE = "MOBMAN_EVAL_START_METHOD"


def start_method() -> str:
    """``fork`` where the platform has it and no module of :data:`FORK_UNSAFE_MODULES` is imported, else ``spawn``.

    A forked worker starts with this process's imports and compiled kernels
    (no start-up to speak of); a spawned one imports everything again and is
    safe with torch and JAX, which saved SB3 and SBX policies bring in.  The
    environment variable :data:`START_METHOD_VARIABLE` overrides the choice
    (``spawn`` for an env of your own whose module starts threads or holds a
    device when it is imported).
    """
    import multiprocessing

    chosen = os.environ.get(START_METHOD_VARIABLE)
    if chosen:
        if chosen not in ("fork", "spawn") or chosen not in multiprocessing.get_all_start_methods():
            raise ValueError(
                f"{START_METHOD_VARIABLE}={chosen!r}: must be 'spawn' or 'fork' (where this platform has it)"
            )
        return chosen
    if "fork" not in multiprocessing.get_all_start_methods():
        return "spawn"
    if any(name in sys.modules for name in FORK_UNSAFE_MODULES):
        return "spawn"
    return "fork"


def _load_compiled_code(args: tuple[str, dict, list, list, bool, int, int], labels: Iterable[str]) -> None:
    """Step each batched policy of ``labels`` once on a small vector env, so that its compiled kernels are loaded.

    Forked workers then inherit the loaded code instead of each reading the
    numba cache (about half a second per process).  ``args`` are the
    workers' :func:`_init_worker` arguments; nothing is recorded.
    """
    from mobman.controllers.base import BATCH_THRESHOLD

    _init_worker(*args[:4], ignore_interrupt=False, parent=None, batch_size=args[6])
    try:
        for label in labels:
            policy = _worker_policy(label)
            if not _batches(policy):
                continue
            vector_env = _worker_vector_env(BATCH_THRESHOLD)
            observation, _ = vector_env.reset(seed=0)
            action, _ = policy.predict(observation, episode_start=np.ones(BATCH_THRESHOLD, dtype=bool))
            vector_env.step(action)
    finally:
        _close_worker()


def _chunks(
    tasks: list[tuple[str, int, bool]],
    workers: int,
    batch_size: int = 1,
    batched_labels: frozenset[str] = frozenset(),
) -> list[list[tuple[str, int, bool]]]:
    """Split ``tasks`` into the work units of ``workers`` processes.

    The untraced tasks of ``batched_labels`` go into chunks of one policy of
    at most ``batch_size`` episodes, split so that every worker gets one;
    the other tasks into chunks of at most 64, about eight per worker.
    With one worker every task is in one chunk: a policy's batch then takes
    the next start as each episode ends.
    """
    workers = max(1, workers)
    if workers == 1:
        return [tasks] if tasks else []
    batched: dict[str, list[tuple[str, int, bool]]] = {}
    single = []
    for task in tasks:
        if batch_size > 1 and task[0] in batched_labels and not task[2]:
            batched.setdefault(task[0], []).append(task)
        else:
            single.append(task)
    # the one-at-a-time chunks (traced episodes among them) first: a worker that ends them takes a batch, instead
    # of one that ends its batch running them while the others idle
    size = max(1, min(64, math.ceil(len(single) / (8 * workers))))
    chunks = [single[i : i + size] for i in range(0, len(single), size)]
    for group in batched.values():
        size = max(1, min(batch_size, math.ceil(len(group) / workers)))
        chunks += [group[i : i + size] for i in range(0, len(group), size)]
    return chunks


#: Batched episodes a worker process gets before another one is started by default.  A forked worker
#: starts with the compiled kernels loaded, so two of them split 1,000 hybrid Reach3R episodes for less
#: wall time than one (measured on 2 cores, same run: 5.1-5.9 s for the whole mobman-eval command with
#: two workers against 6.5-7.9 s with one); each chunk still ends with a tail of nearly idle rows, so
#: small suites stay in one process.
BATCHED_EPISODES_PER_WORKER = 500


def _batched_labels(env_id: str, specs: Sequence[PolicySpec], batch_size: int) -> frozenset[str]:
    """Labels whose untraced episodes the workers step as batches: the recipe says so and the id has a vector env."""
    from mobman.eval.batched import vector_entry_point

    if batch_size <= 1 or vector_entry_point(env_id) is None:
        return frozenset()
    return frozenset(spec.label for spec in specs if spec_predicts_batches(spec))


def default_workers(tasks: Sequence[tuple[str, int, bool]] | None = None, batched_labels: Iterable[str] = ()) -> int:
    """One worker per available core, or fewer for work that runs as batches.

    ``tasks`` are ``(label, episode, traced)``; ``batched_labels`` the labels
    whose untraced episodes a worker steps as a batch.  When every untraced
    task is one of those (traced episodes run one at a time beside them),
    one process per :data:`BATCHED_EPISODES_PER_WORKER` of them is started,
    at least one and at most one per core.
    """
    cores = available_cores()
    batched = frozenset(batched_labels)
    untraced = [label for label, _, traced in tasks or () if not traced]
    if not untraced or any(label not in batched for label in untraced):
        return cores
    return max(1, min(cores, math.ceil(len(untraced) / BATCHED_EPISODES_PER_WORKER)))


def execute(
    env_id: str,
    env_kwargs: Mapping[str, Any],
    specs: Sequence[PolicySpec],
    conditions: Sequence[InitialCondition],
    tasks: Sequence[tuple[str, int, bool]],
    workers: int,
    progress: bool = True,
    batch_size: int = 1,
) -> Iterable[tuple[str, int, dict, dict | None]]:
    """Yield ``(label, episode, metrics, trace)`` for every task, as workers finish them.

    ``workers == 1`` runs in this process (no start-up cost), in the order
    of ``tasks``; more use a pool of processes started by :func:`start_method`
    (forked, with this process's compiled kernels loaded first, unless torch
    or JAX is imported), whose workers return a chunk at a time.  ``batch_size`` is the most
    episodes of one policy a process steps as one batch (1: one at a time).
    """
    from tqdm.auto import tqdm

    tasks = list(tasks)
    args = (
        env_id,
        dict(env_kwargs),
        [s.to_json() for s in specs],
        [c.to_json() for c in conditions],
        workers > 1,
        os.getpid(),
        int(batch_size),
    )
    batched_labels = _batched_labels(env_id, specs, batch_size)

    def progress_bar():
        return tqdm(total=len(tasks), unit="ep", disable=not progress or not tasks, desc="episodes", dynamic_ncols=True)

    if workers <= 1 or len(tasks) <= 1:
        bar = progress_bar()
        _init_worker(*args[:4], ignore_interrupt=False, parent=None, batch_size=batch_size)
        try:
            for chunk in _chunks(tasks, 1, batch_size, batched_labels):
                for result in _iter_chunk(chunk):
                    bar.update(1)
                    yield result
        finally:
            _close_worker()
            bar.close()
        return
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    method = start_method()
    if method == "fork" and batched_labels:
        _load_compiled_code(args, batched_labels)  # once here, not once per worker
    # an executor, not multiprocessing.Pool: a worker that dies (or fails
    # to start) breaks the executor instead of being restarted for ever
    executor = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context(method),
        initializer=_init_worker,
        initargs=args,
    )
    bar = None
    try:
        chunks = _chunks(tasks, workers, batch_size, batched_labels)
        pending = {executor.submit(_run_chunk, chunk) for chunk in chunks}
        # the bar (and its monitor thread) only once the workers are forked
        bar = progress_bar()
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                for result in future.result():
                    bar.update(1)
                    yield result
    except BrokenProcessPool as error:
        message = f"a worker process died ({error}); finished episodes are kept, rerun to resume"
        raise RuntimeError(message) from None
    finally:
        executor.shutdown(wait=True, cancel_futures=True)
        if bar is not None:
            bar.close()


def check_policies(
    env_id: str,
    policies: Sequence[PolicySpec],
    env_kwargs: Mapping[str, Any] | None = None,
    batch_size: int | None = None,
) -> None:
    """Build every policy once on a probe env, so bad input fails before any file or worker exists.

    ``batch_size`` is the run's (``None``: :data:`DEFAULT_BATCH_SIZE`): where
    its episodes will run on the batched core, the core is loaded first, and
    its compiled loops also serve the policies' set-up (the hybrid
    controller's sampled ``L_J``).

    Raises
    ------
    ValueError
        For an unknown env id or env keyword arguments the env refuses.
    PolicyError
        For a policy that cannot be built for this env.
    """
    probe = make_env(env_id, canonical_env_kwargs(env_kwargs))
    if _batched_labels(env_id, policies, DEFAULT_BATCH_SIZE if batch_size is None else batch_size):
        import mobman.envs.batched  # noqa: F401
    try:
        for spec in policies:
            build_policy(spec, probe)
    finally:
        probe.close()


def evaluate(
    env_id: str,
    policies: Sequence[PolicySpec],
    episodes: int,
    out_dir: str | os.PathLike,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    workers: int | None = None,
    reference: str | None = None,
    trace_episodes: Sequence[int] = (0,),
    progress: bool = True,
    command: Sequence[str] | None = None,
    policies_checked: bool = False,
    batch_size: int | None = None,
    executor: Callable[..., Iterable[tuple[str, int, dict, dict | None]]] | None = None,
) -> dict[str, Any]:
    """Score ``policies`` on the first ``episodes`` conditions of the suite ``(env_id, seed)``.

    The results folder is held with :func:`~mobman.eval.storage.exclusive_lock`
    from before its first file is written until the summary is: a second
    process evaluating into the same folder is refused with
    :class:`~mobman.eval.storage.FolderLockedError` before it writes anything.

    Parameters
    ----------
    env_id:
        Registered env id, or ``module:id`` (stored as given).
    policies:
        Recipes with unique labels.
    episodes:
        Number of initial conditions (>= 1).
    out_dir:
        Results folder (created; reopened to resume).
    seed:
        Suite seed.
    env_kwargs:
        Keyword arguments of ``gym.make`` (JSON data), e.g. ``{"backend": "kinematic"}``.
    workers:
        Worker processes; ``None``: one per core, or fewer when every
        episode but the traced ones runs as a batch (:func:`default_workers`).
    reference:
        Label of the reference policy of paired differences (default: the
        first of ``policies``).
    trace_episodes:
        Episodes whose per-step trace is stored for plots.
    progress:
        Show a progress bar.
    command:
        The command line to store (default ``sys.argv``).
    policies_checked:
        The caller has already run :func:`check_policies` on these inputs
        (``mobman-eval`` does, before it locks the folder), so the policies
        are not built a second time here.
    batch_size:
        The most episodes of one policy a process steps as one batch on the
        id's native vector env (``None``: :data:`DEFAULT_BATCH_SIZE`; 1: one
        episode at a time).  Ids without a vector env, policies that do not
        take batches and traced episodes run one at a time whatever it is.
        The records do not depend on it, but for ``us_per_action``.
    executor:
        What runs the tasks, called as :func:`execute` is and yielding what
        it yields (``None``: :func:`execute`, this machine's processes);
        :class:`mobman.eval.cluster.RayExecutor` runs them on a Ray cluster.

    Returns
    -------
    dict
        The summary written to ``summary.json``.

    Raises
    ------
    ValueError
        For bad input (named), damaged results
        (:class:`~mobman.eval.storage.DamagedLogError`) or results of another
        configuration (:class:`~mobman.eval.results.ResultsConflictError`).
    FolderLockedError
        If another process is writing ``out_dir``.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1):
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    batch_size = DEFAULT_BATCH_SIZE if batch_size is None else batch_size
    if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")
    specs = list(policies)
    if not specs:
        raise ValueError("policies must name at least one policy")
    labels = [s.label for s in specs]
    duplicates = sorted({label for label in labels if labels.count(label) > 1})
    if duplicates:
        raise ValueError(f"policy labels must be unique, got {duplicates} more than once")
    if reference is not None and reference not in labels:
        raise ValueError(f"reference {reference!r} is not one of the evaluated policies {labels}")
    env_kwargs = canonical_env_kwargs(env_kwargs)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ResultsConflictError(f"--out {out} exists and is not a directory")
    if not policies_checked:
        check_policies(env_id, specs, env_kwargs, batch_size)
    with ResultsFolder(out).lock():
        return _evaluate_locked(
            env_id,
            specs,
            int(episodes),
            out,
            int(seed),
            env_kwargs,
            None if workers is None else int(workers),
            reference,
            trace_episodes,
            progress,
            command,
            int(batch_size),
            executor or execute,
        )


def _evaluate_locked(
    env_id: str,
    specs: list[PolicySpec],
    episodes: int,
    out_dir: Path,
    seed: int,
    env_kwargs: dict[str, Any],
    workers: int | None,
    reference: str | None,
    trace_episodes: Sequence[int],
    progress: bool,
    command: Sequence[str] | None,
    batch_size: int = 1,
    executor: Callable[..., Iterable[tuple[str, int, dict, dict | None]]] = execute,
) -> dict[str, Any]:
    labels = [s.label for s in specs]
    folder = ResultsFolder(out_dir)
    state = folder.open(env_id, env_kwargs, episodes, seed, specs)
    # read (and check) the log before anything is written: a damaged log
    # is refused with the folder as it was
    done = folder.completed(state.suite)
    conditions = state.suite.conditions[:episodes]
    traced = {int(i) for i in trace_episodes}
    tasks = []
    for spec in specs:
        for condition in conditions:
            index = condition.index
            trace_missing = index in traced and not folder.trace_path(spec, index).exists()
            if (spec.label, index) not in done or trace_missing:
                tasks.append((spec.label, index, index in traced))
    if workers is None:
        workers = default_workers(tasks, _batched_labels(env_id, specs, batch_size))
    record = {
        "argv": list(sys.argv if command is None else command),
        "episodes": episodes,
        "workers": workers,
        "batch_size": batch_size,
        "policies": labels,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "versions": package_versions(),
    }
    state.commands.append(record)
    state.save()

    log = folder.log()
    log.open_for_append()
    clock = _Clock()
    try:
        for label, index, metrics, trace in executor(
            env_id, env_kwargs, specs, conditions, tasks, workers, progress=progress, batch_size=batch_size
        ):
            if (label, index) not in done:
                line = {"policy": label, "episode": index, "seed": state.suite.conditions[index].seed, **metrics}
                log.append(line)
                done[(label, index)] = line
            if trace is not None:
                folder.traces_dir.mkdir(exist_ok=True)
                spec = state.policies[label]
                write_json(folder.trace_path(spec, index), {"policy": label, "episode": index, **trace})
    finally:
        log.close()
    record["timing"] = {"episodes_run": len(tasks), **clock.read()}
    state.save_run()
    first = reference if reference is not None else labels[0]
    # the suite and every line of the log are in memory (the lines as appended): no need to read them back
    return write_run_summary(folder, state, done, reference=first)


class _Clock:
    """Wall time and CPU time (this process and its finished worker processes) since it was made [s]."""

    def __init__(self) -> None:
        self.wall, self.cpu = time.perf_counter(), self._cpu()

    @staticmethod
    def _cpu() -> float:
        try:
            import resource
        except ImportError:  # no getrusage (Windows): this process only
            return time.process_time()
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        return time.process_time() + children.ru_utime + children.ru_stime

    def read(self) -> dict[str, float]:
        """``{"wall_s": .., "cpu_s": ..}``, rounded to milliseconds."""
        return {"wall_s": round(time.perf_counter() - self.wall, 3), "cpu_s": round(self._cpu() - self.cpu, 3)}
