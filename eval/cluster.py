"""Evaluation episodes as Ray tasks: what ``mobman-eval --ray ADDRESS`` runs them with.

:class:`RayExecutor` takes the place of :func:`mobman.eval.runner.execute` in
:func:`~mobman.eval.runner.evaluate`: the same chunks of (policy, episode)
tasks (:func:`mobman.eval.runner._chunks`), each a Ray task that asks for
``cpus_per_task`` CPUs and runs the runner's own chunk function in a Ray
worker process, on whichever node of the cluster Ray places it.  The task
returns its records to the driver, and the driver writes them into the results
folder as a local run does, so no node needs to see the folder and the folder
(suite fingerprint, ``episodes.jsonl``, resume) is the local run's.

Every node needs mobman and its dependencies installed as on the driver
(Ray ships the tasks, not the packages).  Ray is an optional dependency
(``pip install "mobman[cluster]"``) and is imported only here, only when
``--ray`` is given.
"""

from __future__ import annotations

import contextlib
import os
import socket
import sys
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any

from mobman.eval.policies import PolicySpec, spec_predicts_batches
from mobman.eval.suite import InitialCondition

INSTALL_HINT = 'pip install "mobman[cluster]"'
#: ``ADDRESS`` that starts a Ray instance on this machine instead of joining a cluster.
LOCAL_ADDRESS = "local"
#: Seconds an address gets to accept a connection before it is called unreachable.
CONNECT_TIMEOUT = 5.0
#: Ray's switch between cluster addresses (``1``, Linux's default) and the loopback address only (``0``).
LOOPBACK_ONLY_VARIABLE = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def import_ray(address: str | None = None) -> Any:
    """The ``ray`` module, or ``RuntimeError`` telling how to install it.

    For ``address="local"`` a Ray instance started later listens on the
    loopback address only: Ray 2.61 otherwise binds a local instance to the
    machine's routable address, and ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``,
    read when Ray is first imported, makes it use the loopback address as it
    does on macOS (a value already set is kept).
    """
    if address == LOCAL_ADDRESS and "ray" not in sys.modules:
        os.environ.setdefault(LOOPBACK_ONLY_VARIABLE, "0")
    try:
        import ray
    except ImportError as error:
        message = f"--ray needs Ray, which cannot be imported ({error}); install it with: {INSTALL_HINT}"
        raise RuntimeError(message) from None
    return ray


def check_address(address: str, timeout: float = CONNECT_TIMEOUT) -> None:
    """Refuse at once a ``HOST:PORT`` (or ``ray://HOST:PORT``) address where nothing accepts a connection.

    ``ray.init`` keeps retrying an address that does not answer, for minutes;
    this tries one TCP connection instead.  ``local`` and ``auto`` (the
    cluster ``ray start`` last started on this machine, which Ray looks up
    and refuses at once when there is none) are left to Ray.

    Raises
    ------
    ValueError
        For an address of another form, or one that does not answer within ``timeout`` seconds.
    """
    if address in (LOCAL_ADDRESS, "auto"):
        return
    host, colon, port = address.removeprefix("ray://").rpartition(":")
    if not colon or not host or not port.isdigit():
        raise ValueError(f"--ray {address!r} is not HOST:PORT, ray://HOST:PORT, auto or {LOCAL_ADDRESS}")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as error:
        reason = error.strerror or type(error).__name__
        raise ValueError(
            f"no Ray cluster answers at --ray {address} ({reason}); start one there with `ray start --head` "
            "or give the address `ray start` printed"
        ) from None


@contextlib.contextmanager
def ray_connection(address: str) -> Iterator[Any]:
    """Connect this process to the Ray cluster at ``address`` (``ray.init``'s form) and disconnect at the end.

    ``"local"`` starts a Ray instance on this machine for the duration (no
    dashboard; on the loopback address where this process imports Ray first,
    see :func:`import_ray`) and stops it afterwards.  An address where nothing
    answers is refused at once (:func:`check_address`).  Yields the ``ray`` module.
    """
    ray = import_ray(address)
    check_address(address)
    if address == LOCAL_ADDRESS:
        ray.init(include_dashboard=False, log_to_driver=False)
    else:
        ray.init(address=address, log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()


def cluster_cpus(ray: Any) -> int:
    """CPUs of the cluster this process is connected to (at least 1)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


#: The setup a Ray worker process last initialised the runner's worker state with.
_LOADED: dict[str, Any] = {}


def _run_chunk_on_node(setup: tuple, chunk: list[tuple[str, int, bool]]) -> tuple[str, list]:
    """The Ray task: ``(node id, the runner's results of chunk)``.

    A Ray worker process is reused across tasks, so the env, policies and
    vector envs are built once per evaluation setup, as a pool worker builds
    them once per run.
    """
    import ray

    from mobman.eval import runner

    if _LOADED.get("setup") != setup:
        runner._close_worker()
        env_id, env_kwargs, specs, conditions, batch_size = setup
        runner._init_worker(
            env_id, env_kwargs, specs, conditions, ignore_interrupt=False, parent=None, batch_size=batch_size
        )
        _LOADED["setup"] = setup
    return ray.get_runtime_context().get_node_id(), runner._run_chunk(chunk)


class RayExecutor:
    """Runs the tasks of :func:`mobman.eval.runner.evaluate` on the Ray cluster this process is connected to.

    Called as :func:`mobman.eval.runner.execute` is, it yields the same
    ``(label, episode, metrics, trace)`` tuples as chunks finish, in any
    order.  ``workers`` is the number of tasks a policy's batch is split
    over (the cluster's CPUs is the natural choice).  ``nodes`` counts the
    episodes each node (by Ray node id) ran.
    """

    def __init__(self, cpus_per_task: float = 1) -> None:
        self.cpus_per_task = cpus_per_task
        self.nodes: Counter[str] = Counter()

    def __call__(
        self,
        env_id: str,
        env_kwargs: Mapping[str, Any],
        specs: Sequence[PolicySpec],
        conditions: Sequence[InitialCondition],
        tasks: Sequence[tuple[str, int, bool]],
        workers: int,
        progress: bool = True,
        batch_size: int = 1,
    ) -> Iterable[tuple[str, int, dict, dict | None]]:
        from tqdm.auto import tqdm

        from mobman.eval.runner import _chunks

        ray = import_ray()
        tasks = list(tasks)
        if not tasks:
            return
        setup = (env_id, dict(env_kwargs), [s.to_json() for s in specs], [c.to_json() for c in conditions], batch_size)
        batched_labels = frozenset(spec.label for spec in specs if spec_predicts_batches(spec))
        run_chunk = ray.remote(_run_chunk_on_node).options(num_cpus=self.cpus_per_task, max_retries=0)
        setup_ref = ray.put(setup)
        pending = [run_chunk.remote(setup_ref, chunk) for chunk in _chunks(tasks, workers, batch_size, batched_labels)]
        bar = tqdm(total=len(tasks), unit="ep", disable=not progress, desc="episodes", dynamic_ncols=True)
        try:
            while pending:
                finished, pending = ray.wait(pending, num_returns=1)
                try:
                    node, results = ray.get(finished[0])
                except ray.exceptions.RayError as error:
                    message = f"a Ray task failed ({error}); finished episodes are kept, rerun to resume"
                    raise RuntimeError(message) from None
                self.nodes[node] += len(results)
                for result in results:
                    bar.update(1)
                    yield result
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            bar.close()
