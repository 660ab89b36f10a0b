"""A throwaway Ray cluster of separate ``ray start`` nodes on this machine, for tests.

:class:`LocalRayCluster` starts a head node and worker nodes, each a
``ray start --block`` process in its own process group with ``cpus_per_node``
CPUs, sharing a short temporary folder for Ray's session files (Unix socket
paths must stay under about 100 characters).  Everything listens on 127.0.0.1
only, and the clusters take a random token (Ray's token authentication; one per test process), so
nothing beyond this machine can reach it or is reached.

Ray 2.61 turns a loopback ``--node-ip-address`` or ``--address`` into the
machine's routable address (``ray._private.services.resolve_ip_for_localhost``),
and then its servers listen on every interface.  So each node runs Ray's own
``ray start`` entry point in a Python process whose node-address lookup answers
127.0.0.1, and a driver process sets ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``
(:meth:`LocalRayCluster.driver_environment`) before it imports Ray, which makes
the same lookup answer the loopback address there.

:meth:`LocalRayCluster.stop` ends the nodes by process group and Ray's worker
processes (which leave their node's group) by id, found as the nodes'
descendants and by the cluster's token in their environment, whatever state
they are in, and checks that none is left.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LOOPBACK = "127.0.0.1"
#: ``ray start`` with the node-address lookup answering the loopback address.
RAY_START = (
    "import sys\n"
    "from ray._private import services\n"
    f"services.get_node_ip_address = lambda address=None: {LOOPBACK!r}\n"
    "from ray.scripts.scripts import main\n"
    "sys.argv = ['ray', 'start', *sys.argv[1:]]\n"
    "main()\n"
)
#: Longest wait for the nodes to join [s].
START_TIMEOUT = 90.0


def free_port() -> int:
    """A TCP port on the loopback interface that nothing listens on now."""
    with socket.socket() as probe:
        probe.bind((LOOPBACK, 0))
        return probe.getsockname()[1]


#: The token of every cluster this test process starts: a process keeps the first Ray token it loads, so a
#: second cluster with a token of its own would refuse the test process (one module's cluster after another's).
SESSION_TOKEN = secrets.token_hex(32)


class LocalRayCluster:
    """``nodes`` Ray nodes (the first the head) on 127.0.0.1, started by :meth:`start`, ended by :meth:`stop`."""

    def __init__(self, nodes: int = 2, cpus_per_node: int = 1) -> None:
        self.nodes, self.cpus_per_node = nodes, cpus_per_node
        self.port = free_port()
        self.address = f"{LOOPBACK}:{self.port}"
        self.token = SESSION_TOKEN
        self.temp_dir = Path(tempfile.mkdtemp(prefix="mobman-ray-"))
        self.processes: list[subprocess.Popen] = []
        self.node_ids: list[str] = []

    def driver_environment(self) -> dict[str, str]:
        """Variables a driver process needs to join the cluster (set before Ray is imported)."""
        return {"RAY_AUTH_TOKEN": self.token, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}

    def _node_environment(self, head: bool) -> dict[str, str]:
        environment = {**os.environ, "RAY_AUTH_TOKEN": self.token}
        environment.pop("RAY_ADDRESS", None)
        if head:  # the head's own processes then look up the loopback address too
            environment["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
        else:  # a worker node refuses to start with it
            environment.pop("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", None)
        return environment

    def start(self) -> None:
        """Start every node without waiting for them (a worker node retries until the head is up)."""
        common = [f"--num-cpus={self.cpus_per_node}", "--disable-usage-stats", "--block"]
        head = ["--head", f"--node-ip-address={LOOPBACK}", f"--port={self.port}", "--include-dashboard=false"]
        head += [f"--ray-client-server-port={free_port()}", f"--temp-dir={self.temp_dir}"]
        for index in range(self.nodes):
            arguments = head if index == 0 else [f"--address={self.address}"]
            log = open(self.temp_dir / f"node-{index}.log", "wb")
            self.processes.append(
                subprocess.Popen(
                    [sys.executable, "-c", RAY_START, *arguments, *common],
                    env=self._node_environment(head=index == 0),
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                )
            )
            log.close()

    def wait_until_ready(self, ray, timeout: float = START_TIMEOUT) -> list[str]:
        """Join the cluster from this process until every node is alive; returns their node ids.

        ``ray`` is the imported module (imported after
        :meth:`driver_environment` was applied); the connection is closed again.
        """
        deadline = time.monotonic() + timeout
        while True:
            self._check_running()
            try:
                with socket.create_connection((LOOPBACK, self.port), timeout=1):
                    break
            except OSError:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"the Ray head did not listen on {self.address}: {self.logs()}") from None
                time.sleep(0.2)
        ray.init(address=self.address, log_to_driver=False)
        try:
            while True:
                alive = [node["NodeID"] for node in ray.nodes() if node["Alive"]]
                if len(alive) >= self.nodes:
                    self.node_ids = alive
                    return alive
                self._check_running()
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{len(alive)} of {self.nodes} Ray nodes joined: {self.logs()}")
                time.sleep(0.2)
        finally:
            ray.shutdown()

    def _check_running(self) -> None:
        for index, process in enumerate(self.processes):
            if process.poll() is not None:
                raise RuntimeError(f"Ray node {index} ended with {process.returncode}: {self.logs()}")

    def logs(self) -> str:
        """The nodes' ``ray start`` output, for error messages."""
        parts = []
        for log in sorted(self.temp_dir.glob("node-*.log")):
            parts.append(f"--- {log.name}\n{log.read_text(errors='replace')[-2000:]}")
        return "\n".join(parts)

    def kill_node(self, index: int, wait: float = 10.0) -> list[int]:
        """SIGKILL every process of node ``index`` at once, as if its machine died; returns their ids.

        The node's processes are its ``ray start`` process group and that
        process's descendants (Ray's worker processes leave the group, and
        the processes they start are theirs); no other node's process is
        touched.  :meth:`stop` still ends the other nodes and checks that
        nothing is left.

        Raises
        ------
        RuntimeError
            If one of them is still alive after ``wait`` seconds.
        """
        if index == 0:
            raise ValueError("node 0 is the head; killing it ends the cluster (stop() does that)")
        process = self.processes[index]
        group = process.pid
        # frozen first, so that none starts a process the kill would miss (its parent gone, it is nobody's)
        victims: set[int] = set()
        while True:
            found = {group, *_descendants([group])} - victims
            if not found:
                break
            for pid in found:
                _signal(pid, signal.SIGSTOP)
            victims |= found
        _kill_group(group)
        for pid in victims:
            _kill(pid)
        process.wait()
        left = _left([group], sorted(victims), wait=wait)
        if left:
            raise RuntimeError(f"processes {left} of Ray node {index} are still alive")
        return sorted(victims)

    def stop(self, grace: float = 10.0) -> None:
        """End every node and the processes in their process groups, then remove the temporary folder.

        ``ray start --block`` stops its node's processes on ``SIGTERM``; what is
        still in a node's process group after ``grace`` seconds is killed.

        Raises
        ------
        RuntimeError
            If a process of the cluster is still alive afterwards.
        """
        groups = [process.pid for process in self.processes]
        # Ray's worker processes leave their node's process group: they are found as the nodes' descendants
        # now and, in case one was started since, by the cluster's token in their environment
        descendants = _descendants(groups)
        for process in self.processes:
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for process in self.processes:
            try:
                process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for group in groups:
            _kill_group(group)
        for process in self.processes:
            process.wait()  # reap it, so that its group does not look alive
        strays = set(descendants) | set(_processes_with(f"RAY_AUTH_TOKEN={self.token}"))
        strays = sorted(strays - {os.getpid()})
        for pid in strays:
            _kill(pid)
        left = _left(groups, strays, wait=5.0)
        shutil.rmtree(self.temp_dir, ignore_errors=True)
        if left:
            raise RuntimeError(f"Ray processes {left} are still alive")


def _processes_with(variable: str) -> list[int]:
    """Ids of the live processes whose environment holds ``variable`` (``NAME=value``), as far as /proc tells."""
    found = []
    needle = variable.encode()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            environment = (entry / "environ").read_bytes()
        except OSError:  # gone, or not ours to read
            continue
        if needle in environment.split(b"\0") and _state(int(entry.name)) is not None:
            found.append(int(entry.name))
    return found


def _descendants(roots: list[int]) -> list[int]:
    """Ids of the live descendants of the processes ``roots``."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        state = _state(int(entry.name)) if entry.name.isdigit() else None
        if state is not None:
            children.setdefault(state[2], []).append(int(entry.name))
    found, frontier = [], list(roots)
    while frontier:
        kids = children.get(frontier.pop(), [])
        found += kids
        frontier += kids
    return found


def _state(pid: int) -> tuple[str, int, int] | None:
    """``(state letter, process group, parent)`` of a live process, ``None`` for one that ended (a zombie too)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text(errors="replace").rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return None if fields[0] in ("Z", "X") else (fields[0], int(fields[2]), int(fields[1]))


def _kill(pid: int) -> None:
    _signal(pid, signal.SIGKILL)


def _signal(pid: int, signum: int) -> None:
    try:
        os.kill(pid, signum)
    except ProcessLookupError:
        pass


def _kill_group(group: int) -> None:
    try:
        os.killpg(group, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _left(groups: list[int], pids: list[int], wait: float) -> list[int]:
    """The processes of ``groups`` and ``pids`` still alive after up to ``wait`` seconds."""
    deadline = time.monotonic() + wait
    while True:
        left = [pid for pid in pids if _state(pid) is not None]
        for entry in Path("/proc").iterdir():
            state = _state(int(entry.name)) if entry.name.isdigit() else None
            if state is not None and state[1] in groups:
                left.append(int(entry.name))
        if not left or time.monotonic() > deadline:
            return sorted(set(left))
        time.sleep(0.1)
