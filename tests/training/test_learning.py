"""PPO learns an easy reach: a near set-point, a wide tolerance and short episodes, within two minutes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from mobman.training.experiment import Options, RunSettings, start_run
from mobman.training.runs import load_policy

#: Set-point 1-2 m from the end effector, reached when within 0.5 m, episodes of 100 steps (5 s).
EASY = {
    "backend": "kinematic",
    "goal_distance": [1.0, 2.0],
    "success_tolerance": 0.5,
    "max_episode_steps": 100,
}


def success_rate(predict, episodes: int = 50) -> float:
    env = gym.make("mobman/Reach3R-v0", **EASY)
    successes = 0
    for episode in range(episodes):
        obs, _ = env.reset(seed=50_000 + episode)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(predict(obs))
            done = terminated or truncated
        successes += bool(info["is_success"])
    env.close()
    return successes / episodes


def test_ppo_reaches_a_near_set_point(tmp_path):
    settings = RunSettings(
        algo="ppo",
        env_id="mobman/Reach3R-v0",
        run_dir=tmp_path / "easy",
        timesteps=100_000,
        n_envs=64,  # rows of the native vector env, the many-env settings of ppo_many_envs.yml in small
        env_kwargs=dict(EASY),
        hyperparams={
            "n_steps": 32,
            "batch_size": 512,
            "n_epochs": 5,
            "learning_rate": 1e-3,
            "policy_kwargs": "dict(net_arch=[64, 64])",
        },
        eval_freq=0,
        save_freq=0,
        vec_env="native",
    )
    start_run(settings, Options(progress_bar=False, verbose=0, torch_threads=1))
    policy = load_policy(tmp_path / "easy", "mobman/Reach3R-v0")
    rng = np.random.default_rng(0)
    untrained = success_rate(lambda obs: rng.uniform(-1.0, 1.0, 5))
    trained = success_rate(lambda obs: policy.predict(obs)[0])
    assert untrained <= 0.1
    assert trained >= 0.3, f"success rate {trained:.2f} after training (untrained {untrained:.2f})"
