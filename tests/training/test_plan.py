"""A run's inputs resolve once into a frozen, typed plan; env_kwargs of a hyper-parameter file reach the env."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import pytest
import yaml

from mobman.training import experiment as experiment_module
from mobman.training.algorithms import Algorithm
from mobman.training.experiment import Options, open_run, prepare_run
from mobman.training.plan import Resolved, TrainingPlan, plan_run
from mobman.training.runs import RunLayout, load_policy, read_run_info
from tests.training.helpers import fast_settings, run_main

ENV_ID = "mobman/Reach3R-v0"
QUIET = Options(progress_bar=False, verbose=0, torch_threads=1, command="test")


def write_conf(tmp_path, env_kwargs):
    """A one-entry PPO hyper-parameter file for ``ENV_ID`` whose ``env_kwargs`` are ``env_kwargs``."""
    entry = {
        "n_timesteps": 64,
        "policy": "MlpPolicy",
        "n_steps": 64,
        "batch_size": 64,
        "n_epochs": 1,
        "policy_kwargs": "dict(net_arch=[16])",
        "env_kwargs": env_kwargs,
    }
    path = tmp_path / "ppo_env_kwargs.yml"
    path.write_text(yaml.safe_dump({ENV_ID: entry}))
    return path


def test_a_plan_is_frozen_and_typed(tmp_path):
    plan = plan_run(fast_settings("ppo", ENV_ID, tmp_path / "run", timesteps=64))
    assert isinstance(plan, TrainingPlan) and isinstance(plan.algorithm, Algorithm)
    assert isinstance(plan.hyperparams, Resolved) and plan.n_timesteps == 64 and plan.n_envs == 1
    assert type(plan.seed) is int and plan.vec_env == "dummy" and plan.lagrangian is None
    assert plan.observation_space is not None and plan.observation_space["type"] == "Box"
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.seed = 1  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.hyperparams.n_envs = 4  # type: ignore[misc]
    with pytest.raises(TypeError):
        plan.env_kwargs["backend"] = "pymunk"  # type: ignore[index]
    assert not (tmp_path / "run").exists()


class TrainingStartError(Exception):
    """Raised where the first training env would be built."""


def test_a_new_run_builds_one_env_before_training_and_a_resumed_run_none(tmp_path, monkeypatch):
    made: list[str] = []
    real_make = gym.make

    def counting_make(env_id, *args, **kwargs):
        made.append(str(env_id))
        return real_make(env_id, *args, **kwargs)

    def first_training_env(*args, **kwargs):
        raise TrainingStartError(len(made))

    monkeypatch.setattr(gym, "make", counting_make)
    monkeypatch.setattr(experiment_module, "make_vec_env", first_training_env)
    run_dir = tmp_path / "run"
    experiment = prepare_run(fast_settings("ppo", ENV_ID, run_dir, timesteps=64), QUIET)
    with pytest.raises(TrainingStartError, match="^1$"):
        experiment.train()
    made.clear()
    with pytest.raises(TrainingStartError, match="^0$"):
        open_run(run_dir, options=QUIET).train()


def test_env_kwargs_of_the_hyperparameter_file_reach_the_env_below_the_command_lines_and_survive_resume(
    capsys, tmp_path
):
    conf = write_conf(tmp_path, {"success_bonus": 50.0, "max_episode_steps": 20})
    run_dir = tmp_path / "run"
    argv = ["--algo", "ppo", "--env", ENV_ID, "--conf-file", str(conf), "--out", str(run_dir)]
    argv += ["--env-kwargs", "backend=kinematic", "max_episode_steps=50", "--n-envs", "1", "--vec-env", "dummy"]
    argv += ["--eval-freq", "0", "--save-freq", "0", "--no-progress-bar", "-v", "0"]
    status, err = run_main(capsys, argv)
    assert status == 0, err
    merged = {"success_bonus": 50.0, "max_episode_steps": 50, "backend": "kinematic"}
    assert read_run_info(run_dir)["env_kwargs"] == merged
    config = yaml.safe_load(RunLayout(run_dir).config_file.read_text())
    assert config["env_kwargs"] == {"success_bonus": 50.0, "max_episode_steps": 20}
    assert load_policy(run_dir, ENV_ID).env_kwargs == merged
    experiment = open_run(run_dir, timesteps=128, options=QUIET)
    assert dict(experiment.plan.env_kwargs) == merged
    model = experiment.train()
    assert model.get_env().get_attr("task")[0].success_bonus == 50.0
    assert model.num_timesteps >= 128 and read_run_info(run_dir)["env_kwargs"] == merged


def test_env_kwargs_that_are_no_mapping_are_refused_naming_the_file(tmp_path):
    conf = write_conf(tmp_path, [1, 2])
    settings = fast_settings("ppo", ENV_ID, tmp_path / "run", hyperparams_file=str(conf))
    with pytest.raises(ValueError, match=r"ppo_env_kwargs\.yml\[mobman/Reach3R-v0\]: hyper-parameter 'env_kwargs'"):
        prepare_run(settings, QUIET)
    assert not (tmp_path / "run").exists()


def test_an_env_kwargs_key_the_env_does_not_take_is_refused_naming_key_and_file(tmp_path):
    conf = write_conf(tmp_path, {"success_bonus": 50.0, "bonus_for_success": 1.0})
    settings = fast_settings("ppo", ENV_ID, tmp_path / "run", hyperparams_file=str(conf))
    where = r"ppo_env_kwargs\.yml\[mobman/Reach3R-v0\]: env_kwargs: "
    with pytest.raises(ValueError, match=where + r".* keyword argument 'bonus_for_success'"):
        prepare_run(settings, QUIET)
    assert not (tmp_path / "run").exists()
