"""Scoring a saved run with sampled actions: reproducible per episode, whatever the worker split."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from mobman.eval.cli import main as eval_main
from mobman.training.runs import load_policy
from tests.training.conftest import FAST_ENV_KWARGS
from tests.training.helpers import fast_settings, train_fast

ENV = "mobman/Reach3R-v0"
OUTCOME = ("success", "final_error", "steps", "max_jpinv", "min_margin", "total_variation")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sampled") / "sac"
    train_fast(fast_settings("sac", ENV, folder, timesteps=200))
    return folder


def play(policy, seed, steps=5):
    env = gym.make(ENV, **FAST_ENV_KWARGS)
    observation, _ = env.reset(seed=seed)
    actions, start = [], np.array([True])
    for _ in range(steps):
        action, _ = policy.predict(observation, episode_start=start, deterministic=True)
        start = np.array([False])
        actions.append(action)
        observation, *_ = env.step(action)
    return np.array(actions)


def test_sampled_actions_replay_per_episode_and_differ_from_the_mode(run_dir):
    sampled = load_policy(run_dir, ENV, sample_actions=True)
    mode = load_policy(run_dir, ENV)
    first = play(sampled, seed=1)
    play(sampled, seed=2)  # another episode in between changes nothing
    np.testing.assert_array_equal(play(sampled, seed=1), first)
    assert not np.array_equal(play(sampled, seed=2), first)
    assert np.abs(first - play(mode, seed=1)).max() > 1e-3  # deterministic=True is overridden


def test_load_policy_refuses_a_flag_that_is_not_a_boolean(run_dir):
    with pytest.raises(ValueError, match="sample_actions must be True or False, got 'yes'"):
        load_policy(run_dir, ENV, sample_actions="yes")


def test_a_deterministic_policy_has_no_sampled_actions(tmp_path):
    train_fast(fast_settings("td3", ENV, tmp_path / "td3", timesteps=120))
    with pytest.raises(ValueError, match="is td3, whose policy is deterministic"):
        load_policy(tmp_path / "td3", ENV, sample_actions=True)


def episodes(folder):
    rows = [json.loads(line) for line in (folder / "episodes.jsonl").read_text().splitlines()]
    return {(row["policy"], row["episode"]): tuple(row[key] for key in OUTCOME) for row in rows}


def test_harness_scores_sampled_actions_alike_on_one_or_two_workers(run_dir, tmp_path, capsys):
    common = ["--episodes", "4", "--no-progress", "--no-report", "--env-kwargs", "backend=kinematic"]
    common += ["max_episode_steps=50", "--stochastic", str(run_dir), "--policy", str(run_dir)]
    assert eval_main([*common, "--workers", "1", "--out", str(tmp_path / "one")]) == 0
    assert eval_main([*common, "--workers", "2", "--out", str(tmp_path / "two")]) == 0
    capsys.readouterr()
    one, two = episodes(tmp_path / "one"), episodes(tmp_path / "two")
    assert one == two
    labels = {label for label, _ in one}
    assert labels == {"sb3:sac", "sb3:sac:sampled"}
    assert any(one["sb3:sac", i] != one["sb3:sac:sampled", i] for i in range(4))


def test_cli_refuses_sampled_actions_of_a_controller(capsys):
    assert eval_main(["--stochastic", "pinv"]) == 2
    assert "'pinv' is a deterministic controller" in capsys.readouterr().err


def test_cli_needs_a_policy(capsys):
    with pytest.raises(SystemExit) as exit_:
        eval_main(["--episodes", "3"])
    assert exit_.value.code == 2 and "give at least one --policy" in capsys.readouterr().err


def test_sampled_actions_leave_the_callers_torch_stream_alone(run_dir):
    import torch

    policy = load_policy(run_dir, ENV, sample_actions=True)  # loading draws initial weights
    torch.manual_seed(5)
    expected = torch.rand(4)
    torch.manual_seed(5)
    play(policy, seed=1)
    torch.testing.assert_close(torch.rand(4), expected)


def test_two_sampled_policies_stepped_in_turn_draw_as_they_would_alone(run_dir):
    alone = [play(load_policy(run_dir, ENV, sample_actions=True), seed=s) for s in (1, 2)]
    policies = [load_policy(run_dir, ENV, sample_actions=True) for _ in range(2)]
    envs = [gym.make(ENV, **FAST_ENV_KWARGS) for _ in range(2)]
    observations = [env.reset(seed=s)[0] for env, s in zip(envs, (1, 2))]
    actions = [[], []]
    for step in range(5):
        for i in range(2):  # one step of each episode in turn
            start = np.array([step == 0])
            action, _ = policies[i].predict(observations[i], episode_start=start)
            actions[i].append(action)
            observations[i] = envs[i].step(action)[0]
    for i in range(2):
        np.testing.assert_array_equal(np.array(actions[i]), alone[i])


@pytest.fixture(scope="module")
def ppo_run_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sampled") / "ppo"
    train_fast(fast_settings("ppo", ENV, folder, timesteps=64))
    return folder


@pytest.mark.parametrize("run", ["run_dir", "ppo_run_dir"])
def test_sampled_actions_follow_the_policys_own_distribution(request, run):
    """Draws through the per-episode generators have the mean and spread of the model's own sampled predict.

    SAC's squashed Gaussian and PPO's clipped one.
    """
    import torch

    policy = load_policy(request.getfixturevalue(run), ENV, sample_actions=True)
    env = gym.make(ENV, **FAST_ENV_KWARGS)
    observation, _ = env.reset(seed=3)
    draws = 4000
    ours, state = [], None
    for step in range(draws):  # one long episode at a fixed observation
        action, state = policy.predict(observation, state=state, episode_start=np.array([step == 0]))
        ours.append(action)
    torch.manual_seed(0)
    batch = policy.normalize_obs(np.repeat(observation[None], draws, axis=0))
    theirs, _ = policy.model.predict(batch, deterministic=False)
    ours = np.array(ours)
    spread = theirs.std(axis=0)
    assert spread.min() > 1e-3  # a distribution, not a point
    np.testing.assert_allclose(ours.mean(axis=0), theirs.mean(axis=0), atol=float(6 * spread.max() / np.sqrt(draws)))
    np.testing.assert_allclose(ours.std(axis=0), spread, rtol=0.1)
    env.close()
