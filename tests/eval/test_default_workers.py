"""The default worker count: one per core, one process for batched work too small to split."""

import os
import sys

import pytest

from mobman.eval.policies import parse_policy
from mobman.eval.runner import BATCHED_EPISODES_PER_WORKER, default_workers, evaluate
from mobman.eval.storage import read_json

CORES = len(os.sched_getaffinity(0))


def test_batched_work_gets_one_worker_per_share_and_other_work_one_per_core():
    batched = [("hybrid", index, index == 0) for index in range(BATCHED_EPISODES_PER_WORKER)]
    assert default_workers(batched, {"hybrid"}) == 1  # the traced episode runs beside the batch
    more = [("hybrid", index, False) for index in range(3 * BATCHED_EPISODES_PER_WORKER)]
    assert default_workers(more, {"hybrid"}) == min(CORES, 3)
    assert default_workers([*batched, ("model", 0, False)], {"hybrid"}) == CORES
    assert default_workers(batched, ()) == CORES
    assert default_workers() == CORES


def test_evaluate_stores_the_worker_count_it_chose(tmp_path):
    kwargs = {"backend": "kinematic", "max_episode_steps": 30}
    evaluate("mobman/Reach3R-v0", [parse_policy("pinv")], 3, tmp_path, env_kwargs=kwargs, progress=False, batch_size=3)
    assert read_json(tmp_path / "run.json")["commands"][0]["workers"] == 1


def test_workers_are_forked_unless_torch_or_jax_is_imported_or_the_variable_says_otherwise(monkeypatch):
    import types

    from mobman.eval import runner

    monkeypatch.delenv(runner.START_METHOD_VARIABLE, raising=False)
    for name in runner.FORK_UNSAFE_MODULES:
        monkeypatch.delitem(sys.modules, name, raising=False)
    assert runner.start_method() == "fork"
    monkeypatch.setitem(sys.modules, "torch", types.ModuleType("torch"))
    assert runner.start_method() == "spawn"
    monkeypatch.delitem(sys.modules, "torch")
    monkeypatch.setitem(sys.modules, "jax", types.ModuleType("jax"))
    assert runner.start_method() == "spawn"
    monkeypatch.setenv(runner.START_METHOD_VARIABLE, "fork")
    assert runner.start_method() == "fork"
    monkeypatch.setenv(runner.START_METHOD_VARIABLE, "thread")
    with pytest.raises(ValueError, match="MOBMAN_EVAL_START_METHOD='thread'"):
        runner.start_method()
