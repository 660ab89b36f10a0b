"""``compare --ray``: a grid on a real two-node Ray cluster survives its worker node's death and equals a local grid."""

from __future__ import annotations

import json
import re
import sys
import threading
import time
from pathlib import Path

import pytest

from mobman.training import compare, runs
from tests.cluster import free_port
from tests.eval import test_ray_cluster

TIMESTEPS = 1200
#: Small SAC and TD3 runs, one seed each, so one runs on each node (a gradient step every 8 steps from step 100),
#: a checkpoint every 200 steps; seeds are a grid axis like any other (tests/training/test_compare.py).
GRID = ["--algos", "sac", "td3", "--seeds", "1", "--timesteps", str(TIMESTEPS), "--save-freq", "200"]
GRID += ["--hyperparams", "buffer_size=2000", "learning_starts=100", "batch_size=32", "gradient_steps=1"]
GRID += ["policy_kwargs=dict(net_arch=[16])"]
GRID += ["--eval-freq", "0", "--env-kwargs", "backend=kinematic", "max_episode_steps=50"]
GRID += ["--controllers", "hybrid", "pinv", "--episodes", "10", "--no-report", "--no-progress-bar"]
NAMES = ["sac_seed0", "td3_seed0"]
#: Row fields that measure this machine's speed, not the run.
TIMING_FIELDS = {"steps_per_second", "training_seconds"}
#: Evaluation summary fields that measure this machine's speed, not the episodes.
EVAL_TIMING_FIELDS = {"us_per_action"}

#: The two-node cluster (a head and a worker node, one CPU each) of the evaluation's tests, started for this module.
ray_cluster = test_ray_cluster.ray_cluster


@pytest.fixture(scope="module")
def local_grid(ray_cluster, tmp_path_factory):
    """The same grid trained on this machine (two runs at a time), while the cluster's nodes start."""
    out = tmp_path_factory.mktemp("local")
    assert compare.main([*GRID, "--parallel", "2", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def head_node(ray_cluster, local_grid):
    """The head node's id, once both nodes have joined."""
    import ray

    ray_cluster.wait_until_ready(ray)
    ray.init(address=ray_cluster.address, log_to_driver=False)
    try:
        return next(node["NodeID"] for node in ray.nodes() if "node:__internal_head__" in node["Resources"])
    finally:
        ray.shutdown()


@pytest.fixture(scope="module")
def storage(tmp_path_factory):
    return tmp_path_factory.mktemp("storage")


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    """The comparison's own folder (its evaluation, compare.json), kept between the module's commands."""
    return tmp_path_factory.mktemp("out")


def table(out):
    """The comparison's per-run rows (but for their training rate) and per-algorithm verdicts."""
    log = json.loads((out / "compare.json").read_text())
    rows = [{k: v for k, v in row.items() if k not in TIMING_FIELDS} for row in log["results"]]
    return rows, log["targets"]


def summaries(out):
    """Each policy's evaluation summary, but for the time its actions took."""

    def untimed(value):
        if isinstance(value, dict):
            return {k: untimed(v) for k, v in value.items() if k not in EVAL_TIMING_FIELDS}
        return value

    return untimed(json.loads((out / "eval" / "summary.json").read_text())["policies"])


def headers(log_file):
    """The ``# node ...`` lines the runs' tasks wrote into a run's log, one per attempt."""
    return [line for line in log_file.read_text().splitlines() if line.startswith("# node ")]


class WorkerKiller(threading.Thread):
    """Kills the worker node once a run on it has written a checkpoint and is not finished yet."""

    def __init__(self, cluster, head, storage):
        super().__init__(daemon=True)
        self.cluster, self.head, self.storage = cluster, head, storage
        self.victim, self.checkpoint, self.error = None, None, None

    def run(self):
        try:
            deadline = time.monotonic() + 300
            while self.victim is None and time.monotonic() < deadline:
                for name in NAMES:
                    if self._on_worker_with_checkpoint(name):
                        self.cluster.kill_node(1)
                        self.victim = name
                        break
                time.sleep(0.05)
        except BaseException as error:  # noqa: BLE001 - reported by the test
            self.error = error

    def _on_worker_with_checkpoint(self, name):
        log_file, run_dir = self.storage / "logs" / f"{name}.log", self.storage / "runs" / name
        try:
            lines = headers(log_file)
            latest = json.loads((run_dir / runs.CHECKPOINTS / runs.LATEST).read_text())
            status = runs.read_run_info(run_dir)["status"]
        except (OSError, ValueError, KeyError):
            return False
        if not lines or lines[-1].split()[2].rstrip(":") == self.head or status == "finished":
            return False
        self.checkpoint = latest["num_timesteps"]
        return self.checkpoint < TIMESTEPS


def test_a_grid_survives_the_death_of_its_worker_node_and_equals_the_local_grid(
    ray_cluster, local_grid, head_node, storage, out, capsys
):
    killer = WorkerKiller(ray_cluster, head_node, storage)
    killer.start()
    status = compare.main([*GRID, "--ray", ray_cluster.address, "--storage", str(storage), "--out", str(out)])
    killer.join(timeout=5)
    assert killer.error is None and killer.victim is not None, killer.error
    assert status == 0, capsys.readouterr().err
    # every run directory is complete
    for name in NAMES:
        info = runs.read_run_info(storage / "runs" / name)
        assert info["status"] == "finished" and info["num_timesteps"] == TIMESTEPS
        assert (storage / "runs" / name / runs.FINAL / runs.MANIFEST_FILE).is_file()
    # the run on the killed node was retried on the head and resumed from a checkpoint of its first attempt
    first, second = headers(storage / "logs" / f"{killer.victim}.log")
    assert head_node not in first and head_node in second
    checkpoint = re.search(r" from (step_\d+): ", second).group(1)
    assert killer.checkpoint <= runs.checkpoint_step(Path(checkpoint)) < TIMESTEPS
    assert f"--resume {storage / 'runs' / killer.victim}" in second
    commands = (storage / "runs" / killer.victim / "command.txt").read_text().splitlines()
    assert len(commands) == 2 and "--resume" in commands[1]
    entry = next(r for r in json.loads((out / "compare.json").read_text())["runs"] if killer.victim in r["run_dir"])
    assert entry["node"] == head_node and entry["resumed_from"] == checkpoint
    # the same table as on this machine (each run trains on one torch thread, the same way on any node) ...
    assert table(out) == table(local_grid)
    # ... and the same episodes for the controllers and every run that was not interrupted; SB3 restarts the
    # training env's episode when learning continues from a loaded model, so a resumed run's later steps differ
    ray_summary, local_summary = summaries(out), summaries(local_grid)
    resumed = f"sb3:{killer.victim}"
    assert {k: v for k, v in ray_summary.items() if k != resumed} == {
        k: v for k, v in local_summary.items() if k != resumed
    }


def test_a_second_grid_on_the_same_storage_keeps_the_runs_instead_of_training_them_again(
    ray_cluster, local_grid, head_node, storage, out, capsys
):
    before = {name: (storage / "runs" / name / "command.txt").read_text() for name in NAMES}
    capsys.readouterr()
    assert compare.main([*GRID, "--ray", ray_cluster.address, "--storage", str(storage), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert all(f"{name.replace('_seed', ' seed ')}: finished run kept" in printed for name in NAMES)
    assert sorted(path.name for path in (storage / "runs").iterdir()) == NAMES
    assert {name: (storage / "runs" / name / "command.txt").read_text() for name in NAMES} == before
    assert table(out) == table(local_grid)


def _refused(capsys, argv):
    capsys.readouterr()
    assert compare.main(argv) == 2
    return capsys.readouterr().err


def test_an_address_where_no_cluster_answers_is_refused_before_anything_is_written(tmp_path, capsys):
    address = f"127.0.0.1:{free_port()}"
    error = _refused(capsys, [*GRID, "--ray", address, "--storage", str(tmp_path / "s"), "--out", str(tmp_path / "o")])
    assert f"no Ray cluster answers at --ray {address}" in error
    assert not (tmp_path / "s").exists() and not (tmp_path / "o").exists()


def test_a_storage_uri_is_refused_with_what_is_needed_instead(tmp_path, capsys):
    error = _refused(capsys, [*GRID, "--ray", "local", "--storage", "s3://bucket/grid", "--out", str(tmp_path / "o")])
    assert "--storage 's3://bucket/grid' is a URI" in error and "shared filesystem" in error
    assert not (tmp_path / "o").exists()


def test_a_storage_root_that_cannot_be_written_is_named_before_any_run_starts(ray_cluster, head_node, tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    root = blocker / "storage"
    argv = [*GRID, "--ray", ray_cluster.address, "--storage", str(root)]
    error = _refused(capsys, [*argv, "--out", str(tmp_path / "o")])
    assert f"the storage root {str(root)!r} cannot be written" in error
    assert not (tmp_path / "o").exists()


def test_runs_asking_for_more_cpus_than_any_node_has_are_refused(ray_cluster, head_node, tmp_path, capsys):
    argv = [*GRID, "--ray", ray_cluster.address, "--cpus-per-run", "2", "--storage", str(tmp_path / "s")]
    error = _refused(capsys, [*argv, "--out", str(tmp_path / "o")])
    assert "more CPUs than any node" in error and "sac 2, td3 2" in error and "the largest node has 1" in error
    assert not (tmp_path / "s").exists() and not (tmp_path / "o").exists()


def test_ray_without_ray_installed_names_the_extra_to_install(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    error = _refused(capsys, [*GRID, "--ray", "local", "--out", str(tmp_path / "o")])
    assert 'pip install "mobman[cluster]"' in error and not (tmp_path / "o").exists()
