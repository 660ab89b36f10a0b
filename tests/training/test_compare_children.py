"""The comparison script's children end with it: killed outright, stopped by SIGTERM, or interrupted by Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mobman.training import compare

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes from /proc")

#: ``compare`` with the Linux death signal unavailable, so that the watchdog fallback does the work.
WITHOUT_PRCTL = (
    "import sys\nfrom mobman.training import compare\n"
    "compare.parent_death_signal = lambda: None\nsys.exit(compare.main(sys.argv[1:]))"
)

#: A stand-in for ``mobman-train``: reports that it runs, counts SIGINTs, and exits 130 as an interrupted run does.
INTERRUPTIBLE_CHILD = """
import pathlib, signal, sys, time
marker, received = pathlib.Path(sys.argv[1]), []
signal.signal(signal.SIGINT, lambda *_: received.append(1))
marker.write_text("ready")
while not received:
    time.sleep(0.02)
time.sleep(0.5)  # a second SIGINT, if one came, would arrive meanwhile
marker.write_text(f"interrupted {len(received)}")
sys.exit(130)
"""

#: ``train_all`` over one stand-in child, with SIGTERM handled as ``compare.main`` handles it.
TRAIN_ONE = """
import pathlib, sys
from mobman.training import compare
child = [sys.executable, "-c", sys.argv[1], sys.argv[2]]
jobs = [compare.Job("ppo", 0, pathlib.Path(sys.argv[3]), child)]
with compare.sigterm_as_interrupt():
    status = compare.train_all(jobs, 1, pathlib.Path(sys.argv[3]), {}, poll=0.05)
sys.exit(status)
"""


def _stat(pid: int) -> list[str] | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text.rsplit(")", 1)[1].split()  # after "pid (comm)": state, ppid, ...


def descendants(pid: int) -> list[int]:
    """Every living process below ``pid``."""
    parents: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (fields := _stat(int(entry.name))) is not None:
            parents.setdefault(int(fields[1]), []).append(int(entry.name))
    found, frontier = [], [pid]
    while frontier:
        children = parents.get(frontier.pop(), [])
        found += children
        frontier += children
    return found


def alive(pid: int) -> bool:
    fields = _stat(pid)
    return fields is not None and fields[0] not in ("Z", "X")


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def wait_for(condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


LAUNCHERS = {"prctl": ["-m", "mobman.training.compare"], "watchdog": ["-c", WITHOUT_PRCTL]}


@pytest.mark.parametrize("launcher", LAUNCHERS.values(), ids=LAUNCHERS.keys())
def test_killed_compare_takes_its_training_child_with_it(tmp_path, launcher):
    argv = ["--algos", "ppo", "--seeds", "1", "--timesteps", "100000", "--env-kwargs", "backend=kinematic"]
    argv += ["--eval-freq", "0", "--out", str(tmp_path), "--no-progress-bar"]
    script = subprocess.Popen([sys.executable, *launcher, *argv], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    children: list[int] = []
    try:
        trainer = wait_for(
            lambda: next((p for p in descendants(script.pid) if "mobman.training --no-progress-bar" in cmdline(p)), 0),
            60,
            "the mobman-train child",
        )
        time.sleep(0.3)  # the fallback lists the child with its watchdog just after it starts
        children = descendants(script.pid)
        assert trainer in children
        script.kill()
        script.wait()
        wait_for(lambda: not any(alive(p) for p in children), 10, f"children {children} to end")
    finally:
        for pid in {script.pid, *children, *descendants(script.pid)}:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize("how", ["sigterm", "ctrl-c"])
def test_stopped_compare_interrupts_each_child_once_and_waits_for_it(tmp_path, how):
    marker = tmp_path / "child.txt"
    script = subprocess.Popen(
        [sys.executable, "-c", TRAIN_ONE, INTERRUPTIBLE_CHILD, str(marker), str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's foreground job
    )
    try:
        wait_for(lambda: marker.exists() and marker.read_text() == "ready", 30, "the child to start")
        if how == "sigterm":
            os.kill(script.pid, signal.SIGTERM)
        else:
            os.killpg(script.pid, signal.SIGINT)  # what Ctrl-C does: the whole group gets it
        output, _ = script.communicate(timeout=30)
    finally:
        if script.poll() is None:
            os.killpg(script.pid, signal.SIGKILL)
    assert marker.read_text() == "interrupted 1"
    assert script.returncode == (compare.TERMINATED_STATUS if how == "sigterm" else 130)
    assert "training ppo seed 0 interrupted; run the same command to resume it" in output
