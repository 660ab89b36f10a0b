"""Real ``mobman-eval`` processes: one writer per results folder, and workers that end with their parent."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mobman.eval.runner import START_METHOD_VARIABLE
from tests.eval.gated_env import GATE_VARIABLE, GATED_MODULE_ID

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")


def start(gate, out, *extra, start_method=None):
    command = [sys.executable, "-m", "mobman.eval", "--policy", "pinv", "--env", GATED_MODULE_ID]
    command += ["--env-kwargs", "backend=kinematic", "--out", str(out), "--no-report", "--no-progress", *extra]
    environment = {**os.environ, GATE_VARIABLE: str(gate), "PYTHONPATH": str(ROOT)}
    environment.pop(START_METHOD_VARIABLE, None)
    if start_method is not None:
        environment[START_METHOD_VARIABLE] = start_method
    return subprocess.Popen(
        command, cwd=ROOT, env=environment, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def wait_for(condition, what, timeout=60.0, process=None):
    deadline = time.monotonic() + timeout
    while not condition():
        if process is not None and process.poll() is not None:
            raise AssertionError(f"the process ended before {what}: {process.communicate()}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def started_steppers(gate):
    return sorted(p.name for p in Path(gate).glob("started-*"))


def snapshot(folder):
    return {p.name: p.read_bytes() for p in sorted(Path(folder).rglob("*")) if p.is_file()}


def children(pid):
    found = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return found


def alive(pid):
    """Whether ``pid`` is still a running (not zombie) child of the test's run: spawned (a multiprocessing
    command line) or forked (the run's own command line)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z" and (b"multiprocessing" in cmdline or b"mobman.eval" in cmdline)


def test_a_second_writer_of_a_results_folder_is_refused_before_it_writes_anything(tmp_path):
    gate, out = tmp_path / "gate", tmp_path / "out"
    gate.mkdir()
    first = start(gate, out, "--episodes", "2", "--workers", "1")
    try:
        wait_for(lambda: started_steppers(gate), "the first run to step", process=first)
        before = snapshot(out)
        assert f"pid {first.pid}" in (out / ".lock").read_text()
        second = start(gate, out, "--episodes", "3", "--workers", "1")
        _, err = second.communicate(timeout=120)
        assert second.returncode == 2, err
        assert "results folder" in err and str(out) in err and f"pid {first.pid}" in err
        assert "Traceback" not in err
        repair = subprocess.run(
            [sys.executable, "-m", "mobman.eval", "repair", str(out)], cwd=ROOT, capture_output=True, text=True
        )
        assert repair.returncode == 2 and "in use by another process" in repair.stderr
        assert snapshot(out) == before
    finally:
        (gate / "open").write_text("")
        output, err = first.communicate(timeout=120)
    assert first.returncode == 0, err
    run = json.loads((out / "run.json").read_text())
    assert len(run["commands"]) == 1 and run["commands"][0]["episodes"] == 2
    keys = [(line["policy"], line["episode"]) for line in map(json.loads, (out / "episodes.jsonl").open())]
    assert sorted(keys) == [("pinv", 0), ("pinv", 1)]


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_workers_and_the_resource_tracker_end_when_mobman_eval_is_killed(tmp_path, method):
    gate, out = tmp_path / "gate", tmp_path / "out"
    gate.mkdir()
    parent = start(gate, out, "--episodes", "4", "--workers", "2", start_method=method)
    spawned = []
    try:
        wait_for(lambda: len(started_steppers(gate)) == 2, "both workers to step", process=parent)
        spawned = children(parent.pid)
        # two workers, and for spawned ones the resource tracker
        assert len(spawned) >= (3 if method == "spawn" else 2)
        assert all(alive(pid) for pid in spawned)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 5.0
        while any(alive(pid) for pid in spawned) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [pid for pid in spawned if alive(pid)], "children outlived the killed mobman-eval"
    finally:
        (gate / "open").write_text("")
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        for pid in spawned:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_spawned_workers_close_their_pymunk_envs_before_the_interpreter_ends(tmp_path):
    """Batches on the pymunk vector env in spawned workers: no Space is left for the interpreter's shutdown to free
    (pymunk then prints "Exception ignored ... spacefree" once per Space)."""
    command = [sys.executable, "-m", "mobman.eval", "--policy", "pinv", "--episodes", "8", "--workers", "2"]
    command += ["--batch-size", "4", "--env-kwargs", "backend=pymunk", "max_episode_steps=10", "--out", str(tmp_path)]
    command += ["--no-report", "--no-progress"]
    environment = {**os.environ, START_METHOD_VARIABLE: "spawn", "PYTHONPATH": str(ROOT)}
    done = subprocess.run(command, cwd=ROOT, env=environment, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "Exception ignored" not in done.stderr and "pinv: success" in done.stdout
