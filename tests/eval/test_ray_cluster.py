"""``mobman-eval --ray``: a suite sharded over a real two-node Ray cluster equals the local run, and resumes."""

import importlib.util
import re
import shutil
import sys

import pytest

from mobman.eval.cli import main
from mobman.eval.results import EPISODES_FILE, RUN_FILE, SUITE_FILE, TRACES_DIR
from mobman.eval.storage import JsonLines, read_json
from tests.cluster import LocalRayCluster

EPISODES = 200
POLICIES = ["--policy", "hybrid", "--policy", "pinv"]
RUN = [*POLICIES, "--env", "mobman/Reach3R-v0", "--env-kwargs", "backend=kinematic", "--episodes", str(EPISODES)]
QUIET = ["--no-report", "--no-progress"]
#: Record fields that measure this run's speed, not the episode.
TIMING_FIELDS = {"us_per_action"}

needs_ray = pytest.mark.skipif(
    importlib.util.find_spec("ray") is None, reason='ray cannot be imported (pip install "mobman[cluster]")'
)


@pytest.fixture(scope="module")
def ray_cluster():
    """A head and a worker node, one CPU each, started here and stopped at the end whatever happens."""
    if importlib.util.find_spec("ray") is None:
        pytest.skip('ray cannot be imported (pip install "mobman[cluster]")')
    cluster = LocalRayCluster(nodes=2, cpus_per_node=1)
    with pytest.MonkeyPatch.context() as patch:
        for name, value in cluster.driver_environment().items():
            patch.setenv(name, value)
        patch.delenv("RAY_ADDRESS", raising=False)
        try:
            cluster.start()
            yield cluster
        finally:
            cluster.stop()


@pytest.fixture(scope="module")
def local_results(ray_cluster, tmp_path_factory):
    """The local evaluation (one process), run while the cluster's nodes start."""
    out = tmp_path_factory.mktemp("local")
    assert main([*RUN, "--workers", "1", "--out", str(out), *QUIET]) == 0
    return out


@pytest.fixture(scope="module")
def node_ids(ray_cluster, local_results):
    import ray

    return ray_cluster.wait_until_ready(ray)


def records(out):
    lines = JsonLines(out / EPISODES_FILE).read()
    return {(line["policy"], line["episode"]): _untimed(line) for line in lines}


def _untimed(line):
    return {key: value for key, value in line.items() if key not in TIMING_FIELDS}


def nodes_reported(output):
    match = re.search(r"ray: (\d+) episodes ran on (\d+) nodes \((.*)\)", output)
    assert match, output
    shares = dict(part.split() for part in match.group(3).split(", "))
    return int(match.group(1)), {node: int(count) for node, count in shares.items()}


@needs_ray
def test_a_sharded_run_equals_the_local_run_and_uses_both_nodes(ray_cluster, local_results, node_ids, tmp_path, capsys):
    capsys.readouterr()
    out = tmp_path / "sharded"
    assert main([*RUN, "--ray", ray_cluster.address, "--out", str(out), *QUIET]) == 0
    episodes, shares = nodes_reported(capsys.readouterr().out)
    assert episodes == 2 * EPISODES
    assert set(shares) == set(node_ids) and all(count > 0 for count in shares.values())
    local = records(local_results)
    assert len(local) == 2 * EPISODES
    assert records(out) == local
    assert (out / SUITE_FILE).read_bytes() == (local_results / SUITE_FILE).read_bytes()
    command = read_json(out / RUN_FILE)["commands"][-1]
    assert command["workers"] == 2 and "--ray" in command["argv"]


@needs_ray
def test_a_sharded_run_resumes_a_folder_and_runs_only_the_missing_episodes(
    ray_cluster, local_results, node_ids, tmp_path, capsys
):
    # an interrupted run: the folder holds its suite, its command, its traces and the first episodes of the log,
    # the last one cut short
    out = tmp_path / "resumed"
    shutil.copytree(local_results / TRACES_DIR, out / TRACES_DIR)
    for name in (SUITE_FILE, RUN_FILE):
        shutil.copy(local_results / name, out / name)
    lines = (local_results / EPISODES_FILE).read_bytes().splitlines(keepends=True)
    kept = lines[:150]
    (out / EPISODES_FILE).write_bytes(b"".join(kept) + lines[150][:40])  # killed while writing line 151
    capsys.readouterr()
    assert main([*RUN, "--ray", ray_cluster.address, "--out", str(out), *QUIET]) == 0
    episodes, _ = nodes_reported(capsys.readouterr().out)
    assert episodes == 2 * EPISODES - len(kept)
    assert read_json(out / RUN_FILE)["commands"][-1]["timing"]["episodes_run"] == 2 * EPISODES - len(kept)
    assert (out / EPISODES_FILE).read_bytes().startswith(b"".join(kept))
    assert records(out) == records(local_results)


def test_ray_without_ray_installed_fails_at_once_saying_how_to_install_it(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    out = tmp_path / "never"
    assert main([*RUN, "--ray", "local", "--out", str(out), *QUIET]) == 2
    error = capsys.readouterr().err
    assert 'pip install "mobman[cluster]"' in error and "--ray" in error
    assert not out.exists()
