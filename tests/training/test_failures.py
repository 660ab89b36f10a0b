"""The failure probe finds the harness's failures and reads the agent's critic correctly there."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mobman.eval.policies import PolicySpec
from mobman.eval.runner import evaluate
from mobman.training import failures as probe_module
from mobman.training.failures import critic_value, failures, main
from tests.training.conftest import FAST_ENV_KWARGS
from tests.training.helpers import fast_settings, train_fast

#: Set-points are drawn 1-4 m away; a 2.5 m tolerance lets some starts succeed at once, so both outcomes occur.
MIXED = {**FAST_ENV_KWARGS, "success_tolerance": 2.5}
EPISODES = 8


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    folder = tmp_path_factory.mktemp("failures")
    runs = {}
    for algo in ("sac", "td3", "tqc"):
        runs[algo] = folder / algo
        train_fast(fast_settings(algo, "mobman/Reach3R-v0", runs[algo], timesteps=200))
    runs["her"] = folder / "her"  # dict observations
    train_fast(fast_settings("her", "mobman/Reach3RGoal-v0", runs["her"], timesteps=200))
    return folder, runs


def test_failures_are_the_episodes_the_harness_scores_as_failed(trained):
    folder, runs = trained
    summary = evaluate(
        "mobman/Reach3R-v0",
        [PolicySpec("sac", "sb3", str(runs["sac"]))],
        EPISODES,
        folder / "eval",
        env_kwargs=MIXED,
        workers=1,
        progress=False,
        command=["test"],
    )
    scored = [json.loads(line) for line in (folder / "eval" / "episodes.jsonl").read_text().splitlines()]
    failed = sorted(row["episode"] for row in scored if not row["success"])
    assert 0 < len(failed) < EPISODES, "the configuration must mix successes and failures"
    result = failures(runs["sac"], EPISODES, 0, MIXED, samples=50)
    assert [row["episode"] for row in result["failures"]] == failed
    assert summary["policies"]["sac"]["success_rate"]["value"] == pytest.approx(1 - len(failed) / EPISODES)
    by_episode = {row["episode"]: row for row in scored}
    for row in result["failures"]:
        assert row["final_error"] == pytest.approx(by_episode[row["episode"]]["final_error"])


@pytest.mark.parametrize("algo", ["sac", "td3", "tqc", "her"])
def test_probe_figures_are_consistent_with_the_critic(trained, algo):
    _, runs = trained
    (row, *_) = failures(runs[algo], 2, 0, None, samples=200)["failures"]
    assert row["q_best"] >= row["q_action"] and row["gain"] == pytest.approx(row["q_best"] - row["q_action"])
    assert 0.0 <= row["action"] <= 1.0
    assert np.isnan(row["sigma"]) == (algo == "td3")
    assert row["dq_da"] > 0.0


@pytest.mark.parametrize("algo", ["sac", "td3", "tqc"])
def test_critic_value_gradient_matches_finite_differences(trained, algo):
    from mobman.training.runs import load_policy

    _, runs = trained
    model = load_policy(runs[algo], "mobman/Reach3R-v0").model
    model.critic.double()  # float64, so that central differences resolve the gradient
    observation, _ = model.policy.obs_to_tensor(np.linspace(-1.0, 1.0, model.observation_space.shape[0]))
    observation = observation.double()
    action = torch.tensor([[0.1, -0.2, 0.3, 0.0, -0.4]], dtype=torch.float64, requires_grad=True)
    (gradient,) = torch.autograd.grad(critic_value(model, observation, action).sum(), action)
    step = 1e-6
    with torch.no_grad():
        shifted = action.repeat(10, 1)
        for i in range(5):
            shifted[2 * i, i] += step
            shifted[2 * i + 1, i] -= step
        values = critic_value(model, observation, shifted)
    numeric = (values[0::2] - values[1::2]) / (2 * step)
    np.testing.assert_allclose(gradient[0].numpy(), numeric.numpy(), rtol=1e-5, atol=1e-8)
    # one row per action, each the value of its own action
    with torch.no_grad():
        one_by_one = torch.cat([critic_value(model, observation, shifted[i : i + 1]) for i in range(10)])
    np.testing.assert_allclose(one_by_one.numpy(), critic_value(model, observation, shifted).detach().numpy(), 1e-12)


def test_cli_prints_the_table_and_writes_json_atomically(trained, tmp_path, capsys, monkeypatch):
    _, runs = trained
    written = []
    real = probe_module.atomic_write_json
    monkeypatch.setattr(probe_module, "atomic_write_json", lambda path, data: (written.append(path), real(path, data)))
    out = tmp_path / "failures.json"
    assert main([str(runs["td3"]), "--episodes", "2", "--samples", "20", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "of 2 episodes fail on mobman/Reach3R-v0" in text and "|dQ/da|" in text
    assert written == [out]
    assert len(json.loads(out.read_text())["failures"]) == 2


def test_cli_refuses_an_agent_without_an_action_value_critic(tmp_path, capsys):
    run_dir = tmp_path / "ppo"
    train_fast(fast_settings("ppo", "mobman/Reach3R-v0", run_dir, timesteps=64))
    assert main([str(run_dir), "--episodes", "1"]) == 2
    assert "needs an agent with an action-value critic (SAC, TD3, TQC or HER), got PPO" in capsys.readouterr().err


def test_cli_refuses_bad_input(tmp_path, capsys):
    assert main([str(tmp_path), "--episodes", "1"]) == 2
    assert "not a mobman-train run directory" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main([str(tmp_path), "--episodes", "0"])
    assert exit_info.value.code == 2 and "--episodes" in capsys.readouterr().err
