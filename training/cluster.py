"""The runs of a comparison as Ray tasks: what ``python -m mobman.training.compare --ray ADDRESS`` trains with.

:class:`RayTrainer` takes the place of :func:`mobman.training.compare.train_all`:
every (algorithm, seed) run of the grid becomes one Ray task asking for the
CPUs the run needs (:func:`run_cpus`).  The task runs on whichever node Ray
places it and there runs the same ``mobman-train`` command a local comparison
runs (:func:`mobman.training.compare.train_command`, worked out on the node
when the task starts), into the run's directory under the storage root, with
its output appended to ``logs/<algo>_seed<seed>.log`` there.

A run whose node dies (or whose training process is killed) is retried by
Ray (``max_retries``; a killed process raises :class:`RunKilledError`, which
``retry_exceptions`` names), and the retry finds the run directory the first
attempt left: ``train_command`` then gives ``mobman-train --resume``, which
continues from the newest complete checkpoint, as after any interruption.
So the run directories are the resume mechanism, and the storage root must
be one folder that every node mounts at the same path (NFS, a cluster
filesystem): the run directories are written with ``flock`` locks and
renamed into place, which object stores (``s3://`` and other URIs) do not
offer, so URIs are refused (:func:`storage_root`).

Before any run starts, :func:`check_cluster` has every live node write to the
storage root and read a file the driver wrote there, and compares the runs'
CPUs with the largest node's.  Every node needs mobman and its dependencies
installed as on the driver (Ray ships the tasks, not the packages).  Ray is
imported only with ``--ray`` (:func:`mobman.eval.cluster.import_ray`).
"""

from __future__ import annotations

import argparse
import re
import secrets
import shlex
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mobman.eval.storage import atomic_write_text

#: Times Ray runs a run's task again after its node died or its training process was killed.
DEFAULT_RETRIES = 3
#: Seconds the probe tasks of :func:`check_cluster` may take on the nodes.
PROBE_TIMEOUT = 120.0
#: Seconds the runs get to write a checkpoint and end after Ctrl-C.
CANCEL_GRACE = 120.0
#: Seconds between a task's looks at its training process.
POLL_INTERVAL = 0.2

_URI = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")


class RunKilledError(RuntimeError):
    """A run's ``mobman-train`` process ended by a signal (the OOM killer, its node's processes ending).

    Raised in the task so that Ray retries it (``retry_exceptions``); the
    retry resumes the run from its newest complete checkpoint.
    """


def storage_root(text: str, absolute: bool = True) -> Path:
    """``--storage`` as a path, made absolute (the same on every node) when ``absolute``.

    Raises
    ------
    ValueError
        For a URI (``s3://``, ``gs://``, ``file://``, ...): run directories need a shared filesystem path.
    """
    if _URI.match(text):
        raise ValueError(
            f"--storage {text!r} is a URI; give a filesystem path that every node mounts at the same place (NFS "
            "or another shared filesystem): run directories are locked with flock and written by renaming files, "
            "which object stores do not offer"
        )
    path = Path(text).expanduser()
    return path.resolve() if absolute else path


def run_cpus(algo: str, args: argparse.Namespace, framework: str | None = None, conf_file: str | None = None) -> int:
    """CPUs the Ray task of one run asks for: ``--cpus-per-run``, else what the run keeps busy.

    A run trains with one torch thread and steps its envs in its own process
    (``dummy`` and ``native`` vector envs): one CPU.  With ``--vec-env
    subproc`` each env has a process of its own: ``n_envs`` CPUs (from
    ``--n-envs``, else ``--hyperparams n_envs=...``, else the entry of the
    run's own hyper-parameter file: ``conf_file`` in ``framework``, the
    packaged file of the default framework when both are ``None``), the
    learner running while they wait.
    """
    if args.cpus_per_run is not None:
        return int(args.cpus_per_run)
    if args.vec_env != "subproc":
        return 1
    if args.n_envs:
        return int(args.n_envs)
    from mobman.envs.arguments import parse_assignments
    from mobman.training.algorithms import DEFAULT_FRAMEWORK, get_algorithm
    from mobman.training.hyperparams import load_hyperparams

    algorithm = get_algorithm(algo, framework or DEFAULT_FRAMEWORK)
    overrides = parse_assignments(args.hyperparams, "--hyperparams")
    return max(1, int(load_hyperparams(algorithm, args.env, overrides, path=conf_file).get("n_envs", 1)))


# ---------------------------------------------------------------- checks before anything starts
def _probe_storage(root: str, probe: str, expected: str) -> tuple[str, str | None]:
    """The Ray task of :func:`check_cluster`: ``(node id, why this node cannot use root, or None)``."""
    import ray

    node = ray.get_runtime_context().get_node_id()
    try:
        seen = (Path(root) / probe).read_text()
    except OSError as error:
        return node, f"cannot read the driver's file there ({error.strerror or error}): the folder is not shared"
    if seen != expected:
        return node, "sees another folder at that path (not the driver's)"
    own = Path(root) / f"{probe}-{node}"
    try:
        atomic_write_text(own, node)
        own.unlink()
    except OSError as error:
        return node, f"cannot write there ({error.strerror or error})"
    return node, None


def check_cluster(ray: Any, root: Path, cpus: dict[str, int], address: str) -> list[dict[str, Any]]:
    """Check, before anything starts, that the cluster can train every run into ``root``; its live nodes.

    The driver creates ``root`` and writes a file there; a task pinned to
    each live node reads that file and writes one of its own, so a node
    that cannot reach or write the storage root is named.  ``cpus`` maps
    each algorithm to the CPUs its runs ask for; none may exceed the largest
    node's.

    Raises
    ------
    ValueError
        Naming the storage root and the node, or the runs and the largest node's CPUs.
    """
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    nodes = [node for node in ray.nodes() if node.get("Alive")]
    largest = max((int(node.get("Resources", {}).get("CPU", 0)) for node in nodes), default=0)
    too_big = {algo: n for algo, n in cpus.items() if n > largest}
    if too_big:
        asked = ", ".join(f"{algo} {n}" for algo, n in too_big.items())
        raise ValueError(
            f"the runs ask for more CPUs than any node of the Ray cluster at {address} has ({asked}; the largest "
            f"node has {largest}): ask for fewer CPUs per run, or add larger nodes"
        )
    probe, token = f".mobman-probe-{secrets.token_hex(8)}", secrets.token_hex(16)
    try:
        root.mkdir(parents=True, exist_ok=True)
        atomic_write_text(root / probe, token)
    except OSError as error:
        raise ValueError(f"the storage root {str(root)!r} cannot be written: {error.strerror or error}") from None
    try:
        task = ray.remote(_probe_storage)
        pending = {}
        for node in nodes:
            pinned = NodeAffinitySchedulingStrategy(node["NodeID"], soft=False)
            options = task.options(num_cpus=0, max_retries=0, scheduling_strategy=pinned)
            pending[options.remote(str(root), probe, token)] = node
        done, late = ray.wait(list(pending), num_returns=len(pending), timeout=PROBE_TIMEOUT)
        problems = []
        for ref in late:
            ray.cancel(ref, force=True)
            problems.append(f"node {pending[ref]['NodeManagerAddress']} did not answer in {PROBE_TIMEOUT:.0f} s")
        for ref in done:
            try:
                _, problem = ray.get(ref)
            except ray.exceptions.RayError as error:  # the node died since ray.nodes() listed it: no run goes there
                print(f"note: node {pending[ref]['NodeManagerAddress']} is gone ({type(error).__name__})")
                continue
            if problem is not None:
                problems.append(f"node {pending[ref]['NodeManagerAddress']} {problem}")
    finally:
        (root / probe).unlink(missing_ok=True)
    if problems:
        raise ValueError(
            f"the storage root {str(root)!r} must be one folder every node can write at that path: "
            + "; ".join(problems)
        )
    return nodes


# ---------------------------------------------------------------- one run, on a node
def _train_on_node(
    algo: str, seed: int, run_dir: str, args: argparse.Namespace, log_path: str, backend: str | None = None
) -> dict[str, Any]:
    """The Ray task of one run: train (create, resume or keep) it as ``mobman-train`` does; what happened.

    The command is worked out here, when the task starts, so a retry after a
    node died resumes the run its first attempt left.  ``mobman-train`` runs
    as a child process bound to this worker's life
    (:class:`~mobman.training.compare.ChildProcesses`); Ray's cancel (the
    driver's Ctrl-C) reaches this task as ``KeyboardInterrupt`` and is handed
    on as SIGINT, so the run writes a checkpoint before it ends.
    """
    import ray

    from mobman.training import runs
    from mobman.training.compare import ChildProcesses, train_command

    node = ray.get_runtime_context().get_node_id()
    run_dir_path = Path(run_dir)
    command = train_command(algo, seed, run_dir_path, args, backend)
    result: dict[str, Any] = {"node": node, "status": 0, "seconds": 0.0, "resumed_from": None, "command": command}
    if not command:
        return result
    if runs.is_run_dir(run_dir_path):
        chosen = runs.find_checkpoint(run_dir_path).folder
        result["resumed_from"] = chosen.name if chosen is not None else None
    started = time.perf_counter()
    Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a") as output:
        whence = f" from {result['resumed_from']}" if result["resumed_from"] else ""
        output.write(f"# node {node}{whence}: {shlex.join(command[1:])}\n")
        output.flush()
        with ChildProcesses() as children:
            process = children.start(command, stdout=output, stderr=subprocess.STDOUT)
            try:
                # polled, not waited for: Ray's cancel raises KeyboardInterrupt only between bytecodes
                while (code := children.waited(process, process.poll())) is None:
                    time.sleep(POLL_INTERVAL)
            except KeyboardInterrupt:
                process.send_signal(signal.SIGINT)
                code = children.wait(process)
    if code < 0:
        where = f" ({backend})" if backend else ""
        raise RunKilledError(f"training {algo} seed {seed}{where} was killed by signal {-code} on node {node}")
    result.update(status=code, seconds=time.perf_counter() - started)
    return result


# ---------------------------------------------------------------- the grid
class RayTrainer:
    """Trains the jobs of a comparison as Ray tasks on the cluster ``ray`` is connected to.

    Called as :func:`~mobman.training.compare.train_all` is (without its
    local ``parallel``), it returns 0 or the first failure's status and
    lists every finished run in ``log["runs"]``, in the jobs' order, with
    its wall time, the node it ended on and the checkpoint its last attempt
    resumed from.  After a failure the other runs' tasks are cancelled (Ray's
    cancel raises ``KeyboardInterrupt`` in a task, which hands SIGINT on to
    its run: it writes a checkpoint and ends) and waited for up to
    :data:`CANCEL_GRACE` seconds; a run still going then ends with the
    driver and keeps its last periodic checkpoint.  Either way the same
    command resumes them.  Ctrl-C does the same and returns 130 (143 after
    SIGTERM).
    """

    def __init__(self, ray: Any, args: argparse.Namespace, cpus: dict[str, int], retries: int = DEFAULT_RETRIES):
        self.ray = ray
        self.args = args
        self.cpus = cpus
        self.retries = retries

    def __call__(self, jobs: Sequence[Any], log_dir: Path, log: dict) -> int:
        from mobman.training.compare import PROG, TERMINATED_STATUS, Terminated

        ray = self.ray
        task = ray.remote(_train_on_node)
        pending: dict[Any, int] = {}
        finished: dict[int, dict[str, Any]] = {}
        args_ref = ray.put(self.args)
        for index, job in enumerate(jobs):
            if not job.command:
                print(f"{job.name}: finished run kept ({job.run_dir})")
                finished[index] = {"seconds": 0.0, "node": None, "resumed_from": None}
                continue
            path = log_dir / f"{job.log_name}.log"
            options = task.options(
                num_cpus=self.cpus[job.algo], max_retries=self.retries, retry_exceptions=[RunKilledError]
            )
            ref = options.remote(job.algo, job.seed, str(job.run_dir), args_ref, str(path), job.backend)
            pending[ref] = index
            print(f"training {job.name} on the cluster (output in {path})", flush=True)
        failure = 0
        try:
            while pending and not failure:
                ready, _ = ray.wait(list(pending), num_returns=1)
                index = pending.pop(ready[0])
                what = f"training {jobs[index].name}"
                try:
                    result = ray.get(ready[0])
                except ray.exceptions.RayError as error:
                    failure = 1
                    print(f"{PROG}: error: {what} failed on the cluster: {error}", file=sys.stderr)
                    continue
                if result["status"] != 0:
                    failure = result["status"]
                    print(f"{PROG}: error: {what} failed ({failure}); see its log", file=sys.stderr)
                    continue
                finished[index] = result
                whence = f", resumed from {result['resumed_from']}" if result["resumed_from"] else ""
                print(f"{what}: trained on node {result['node']} in {result['seconds']:.1f} s{whence}", flush=True)
        except KeyboardInterrupt as interrupt:
            failure = TERMINATED_STATUS if isinstance(interrupt, Terminated) else 130
        finally:
            if pending:
                self._cancel(list(pending))
                if failure in (130, TERMINATED_STATUS):
                    print(f"{PROG}: training interrupted; run the same command to resume it", file=sys.stderr)
            log["runs"] = [
                job.record(**{key: finished[index][key] for key in ("seconds", "node", "resumed_from")})
                for index, job in enumerate(jobs)
                if index in finished
            ]
        return failure

    def _cancel(self, refs: list[Any]) -> None:
        """Interrupt the runs of ``refs`` (each writes a checkpoint) and wait for them to end."""
        ray = self.ray
        for ref in refs:
            ray.cancel(ref, force=False)
        ray.wait(refs, num_returns=len(refs), timeout=CANCEL_GRACE)
