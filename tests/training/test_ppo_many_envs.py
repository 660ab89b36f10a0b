"""The many-env PPO configuration and the benchmark that times it against the 8-env one."""

from __future__ import annotations

import json

import pytest

from mobman.training.algorithms import get_algorithm
from mobman.training.experiment import resolve_hyperparams
from mobman.training.hyperparams import hyperparams_folder, load_hyperparams
from tests.benchmark_scripts import load_benchmark
from tests.training.helpers import fast_settings, train_fast

ENV_ID = "mobman/Reach3R-v0"
MANY_ENVS_FILE = hyperparams_folder() / "ppo_many_envs.yml"


@pytest.fixture
def benchmark():
    """The benchmark script as a module (it lives outside the package)."""
    return load_benchmark("ppo_many_envs")


def test_many_env_file_loads_through_the_hyperparameter_loader():
    algorithm = get_algorithm("ppo")
    config = load_hyperparams(algorithm, ENV_ID, path=MANY_ENVS_FILE)
    resolved = resolve_hyperparams(algorithm, config, ENV_ID, {"backend": "kinematic"})
    assert resolved.n_envs >= 128
    assert resolved.model_kwargs["batch_size"] >= 2048
    assert resolved.model_kwargs["n_epochs"] <= 5
    assert resolved.normalize is not None


def test_many_env_file_trains_two_rollouts_on_the_native_vec_env(tmp_path):
    config = load_hyperparams(get_algorithm("ppo"), ENV_ID, path=MANY_ENVS_FILE)
    # The file's settings with fewer envs, so that a rollout is one minibatch and the test stays fast;
    # two rollouts outlast the fast tests' 50-step episodes, so rows autoreset.
    n_envs = config["batch_size"] // config["n_steps"]
    steps = 2 * n_envs * config["n_steps"]
    settings = fast_settings(
        "ppo", ENV_ID, tmp_path / "run", timesteps=steps, n_envs=n_envs, hyperparams={},
        hyperparams_file=str(MANY_ENVS_FILE), vec_env="native",
    )  # fmt: skip
    model = train_fast(settings)
    assert model.num_timesteps == steps
    assert model.n_envs == n_envs
    assert model.get_env().venv.__class__.__name__ == "GymnasiumVecEnv"
    assert json.loads((tmp_path / "run" / "run.json").read_text())["status"] == "finished"


def test_stop_at_success_ends_training_at_the_first_evaluation_that_reaches_the_target(tmp_path, benchmark):
    rates = iter([0.5, 0.95, 1.0])
    stopper = benchmark.StopAtSuccess(lambda model: next(rates), eval_freq=64, target=0.9)
    settings = fast_settings("ppo", ENV_ID, tmp_path / "run", timesteps=2_000)
    from mobman.training.experiment import Options, prepare_run

    options = Options(progress_bar=False, verbose=0, command="test", callbacks=[stopper])
    model = prepare_run(settings, options).train()
    assert [entry[:2] for entry in stopper.evaluations] == [(64, 0.5), (128, 0.95)]
    assert stopper.reached[:2] == (128, 0.95)
    assert model.num_timesteps < 2_000


def test_benchmark_writes_its_result_and_skips_stored_configs_on_a_rerun(tmp_path, benchmark, monkeypatch):
    trained = []

    def fake_train(name, args, folder):
        trained.append(name)
        wall = {"baseline": 100.0, "many_envs": 40.0}[name]
        return {"reached": True, "steps": 1000, "success": 0.9, "wall_s": wall, "steps_per_s": 1000 / wall}

    monkeypatch.setattr(benchmark, "train_config", fake_train)
    out = tmp_path / "result.json"
    assert benchmark.main(["--seed", "3", "--budget", "5000", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["settings"]["seed"] == 3 and result["settings"]["budget"] == 5000
    assert result["ratio"] == pytest.approx(2.5)
    assert trained == ["baseline", "many_envs"]
    assert benchmark.main(["--seed", "3", "--budget", "5000", "--out", str(out)]) == 0
    assert trained == ["baseline", "many_envs"]
    assert benchmark.main(["--seed", "4", "--budget", "5000", "--out", str(out), "--configs", "baseline"]) == 0
    assert trained == ["baseline", "many_envs", "baseline"]


def test_benchmark_refuses_a_target_outside_the_unit_interval(benchmark, capsys):
    with pytest.raises(SystemExit):
        benchmark.build_parser().parse_args(["--target", "1.5"])
    assert "must be in (0, 1]" in capsys.readouterr().err
