"""Each algorithm trains a few hundred steps, saves a complete run and loads back through load_policy."""

from __future__ import annotations

import importlib
import json

import gymnasium as gym
import numpy as np
import pytest
import yaml
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import mobman.envs  # noqa: F401
from mobman.training import runs
from mobman.training.runs import is_run_dir, load_policy
from tests.training.conftest import FAST_ENV_KWARGS, FAST_HYPERPARAMS
from tests.training.helpers import fast_settings, train_fast

CASES = [
    ("ppo", "mobman/Reach3R-v0"),
    ("sac", "mobman/Reach3R-v0"),
    ("td3", "mobman/Reach3R-v0"),
    ("tqc", "mobman/Reach3R-v0"),
    ("her", "mobman/Reach3RGoal-v0"),
]


def _scalar_tags(run_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (folder,) = (run_dir / runs.TENSORBOARD).iterdir()
    accumulator = EventAccumulator(str(folder))
    accumulator.Reload()
    return accumulator, set(accumulator.Tags()["scalars"])


def _harness_loader():
    """The evaluation harness's policy builder, if ``mobman.eval`` provides one."""
    try:
        module = importlib.import_module("mobman.eval.policies")
    except ImportError:
        return None
    if not (hasattr(module, "build_policy") and hasattr(module, "PolicySpec")):
        return None
    return lambda run_dir, env: module.build_policy(module.PolicySpec("trained", "sb3", str(run_dir)), env)


@pytest.mark.parametrize(("algo", "env_id"), CASES)
def test_train_save_load_predict(tmp_path, algo, env_id):
    run_dir = tmp_path / algo
    model = train_fast(fast_settings(algo, env_id, run_dir, timesteps=300, eval_freq=200, eval_episodes=1))
    assert model.num_timesteps >= 300
    assert is_run_dir(run_dir)
    info = json.loads((run_dir / runs.RUN_FILE).read_text())
    assert info["status"] == "finished" and info["env_id"] == env_id and info["seed"] == 0
    config = yaml.safe_load((run_dir / "config.yml").read_text())
    assert config["n_timesteps"] == 300 and config["n_envs"] == 1
    assert "stable-baselines3" in yaml.safe_load((run_dir / "versions.yml").read_text())
    assert (run_dir / "command.txt").read_text() == "test\n"
    assert (run_dir / "evaluations.npz").is_file() and (run_dir / runs.BEST / runs.MODEL_FILE).is_file()
    checkpoint = runs.latest_checkpoint(run_dir)
    assert checkpoint is not None and (checkpoint / runs.RNG_FILE).is_file()
    assert (checkpoint / runs.REPLAY_BUFFER_FILE).is_file() == (algo != "ppo")

    _, tags = _scalar_tags(run_dir)
    assert {"mobman/success_rate", "mobman/ep_cost", "mobman/ep_jpinv_max", "mobman/ep_margin_min"} <= tags

    policy = load_policy(run_dir, env_id)
    env = gym.make(env_id, **FAST_ENV_KWARGS)
    obs, _ = env.reset(seed=3)
    action, _ = policy.predict(obs)
    assert env.action_space.contains(action.astype(np.float32))
    if policy.obs_normalizer is not None:
        expected, _ = model.predict(model.get_vec_normalize_env().normalize_obs(obs), deterministic=True)
        np.testing.assert_allclose(action, expected, rtol=1e-5, atol=1e-6)
    harness_loader = _harness_loader()
    if harness_loader is not None:
        # Score the policy the way the evaluation harness loads it.
        policy = harness_loader(run_dir, env)
    mean_reward, _ = evaluate_policy(policy, Monitor(env), n_eval_episodes=2)
    assert np.isfinite(mean_reward)
    env.close()


def test_load_policy_refuses_another_env(tmp_path):
    run_dir = tmp_path / "ppo"
    train_fast(fast_settings("ppo", "mobman/Reach3R-v0", run_dir, timesteps=64))
    with pytest.raises(ValueError, match="trained for 'mobman/Reach3R-v0', not for 'mobman/ReachRPR-v0'"):
        load_policy(run_dir, "mobman/ReachRPR-v0")


def test_load_policy_refuses_a_directory_without_run_or_model(tmp_path):
    assert not is_run_dir(tmp_path)
    with pytest.raises(ValueError, match="not a mobman-train run directory"):
        load_policy(tmp_path, "mobman/Reach3R-v0")
    (tmp_path / runs.RUN_FILE).write_text(
        json.dumps({"format": runs.RUN_FORMAT, "algo": "ppo", "env_id": "mobman/Reach3R-v0"})
    )
    assert is_run_dir(tmp_path)
    with pytest.raises(ValueError, match="holds no last model"):
        load_policy(tmp_path, "mobman/Reach3R-v0")


def test_lagrangian_run_logs_the_multiplier(tmp_path):
    from mobman.training.experiment import LagrangianSettings

    run_dir = tmp_path / "lagrangian"
    # epsilon = 10 puts every step inside the margin band: cost 1 on each step, far above the budget.
    settings = fast_settings(
        "ppo",
        "mobman/Reach3R-v0",
        run_dir,
        timesteps=256,
        env_kwargs={**FAST_ENV_KWARGS, "epsilon": 10.0},
        lagrangian=LagrangianSettings(budget=0.05, multiplier_lr=0.5, update_interval=64),
        hyperparams={**FAST_HYPERPARAMS["ppo"], "normalize": True},
        eval_freq=128,  # the eval env has no penalty wrapper under its VecNormalize
        eval_episodes=1,
    )
    train_fast(settings)
    accumulator, tags = _scalar_tags(run_dir)
    assert "lagrangian/multiplier" in tags
    assert accumulator.Scalars("lagrangian/multiplier")[-1].value > 0.5
    assert [event.step for event in accumulator.Scalars("eval/mean_reward")] == [128, 256]
