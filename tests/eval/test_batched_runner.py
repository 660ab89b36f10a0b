"""The batched episode loop writes the same records as one episode at a time."""

import pytest

import mobman.eval.batched as batched
from mobman.controllers.base import ScriptedPolicy
from mobman.eval.cli import main
from mobman.eval.policies import PolicySpec, parse_policy
from mobman.eval.results import EPISODES_FILE
from mobman.eval.runner import evaluate
from mobman.eval.storage import JsonLines, read_json

REACH, PATH = "mobman/Reach3R-v0", "mobman/PathFollow3R-v0"
#: Short episodes: some end at the goal, some at the time limit.
SHORT = {"backend": "kinematic", "max_episode_steps": 250}
HYBRID, PINV = parse_policy("hybrid"), parse_policy("pinv")
TEST_LAW = PolicySpec("test-pinv", "factory", "tests.eval.reference_policies:make_pinv")


def records(out):
    """Episode lines by (policy, episode), without the measured ``us_per_action``."""
    return {
        (line["policy"], line["episode"]): {k: v for k, v in line.items() if k != "us_per_action"}
        for line in JsonLines(out / EPISODES_FILE).read()
    }


def run(out, env_id, policies, batch_size, episodes=7, env_kwargs=SHORT):
    return evaluate(
        env_id,
        policies,
        episodes,
        out,
        seed=3,
        env_kwargs=env_kwargs,
        workers=1,
        progress=False,
        trace_episodes=(),
        batch_size=batch_size,
    )


def counting(monkeypatch):
    """Count the episodes that :func:`mobman.eval.batched.run_batch` yields."""
    whole_batch, counted = batched.run_batch, []

    def counted_batch(*args, **kwargs):
        for result in whole_batch(*args, **kwargs):
            counted.append(result[0].index)
            yield result

    monkeypatch.setattr(batched, "run_batch", counted_batch)
    return counted


@pytest.mark.parametrize("env_id", [REACH, PATH])
def test_batched_records_equal_sequential_records(tmp_path, monkeypatch, env_id):
    run(tmp_path / "one", env_id, [HYBRID, PINV], batch_size=1)
    counted = counting(monkeypatch)
    described = []  # a batch records the controllers' modes as codes, not as a dict per row and step
    monkeypatch.setattr(ScriptedPolicy, "describe", lambda self, state: described.append(state))
    # 7 episodes in batches of 3: rows take new starts as episodes end, and run out
    run(tmp_path / "batch", env_id, [HYBRID, PINV], batch_size=3)
    assert sorted(counted) == sorted(list(range(7)) * 2)
    assert described == []
    sequential, batch = records(tmp_path / "one"), records(tmp_path / "batch")
    assert len(sequential) == 14
    assert batch == sequential
    ends = {line["truncated"] for line in sequential.values()}
    assert ends == {0.0, 1.0} or env_id == PATH


def test_a_batch_reports_its_cpu_time_per_action(tmp_path):
    run(tmp_path, REACH, [HYBRID], batch_size=4, episodes=4)
    lines = JsonLines(tmp_path / EPISODES_FILE).read()
    assert all(line["us_per_action"] > 0 for line in lines)
    command = read_json(tmp_path / "run.json")["commands"][0]
    assert command["batch_size"] == 4
    assert command["timing"]["episodes_run"] == 4
    assert command["timing"]["wall_s"] >= 0 and command["timing"]["cpu_s"] >= 0


def test_sb3_model_records_equal_sequential_records(tmp_path):
    from stable_baselines3 import PPO

    from mobman.envs.ids import make_env
    from mobman.eval.policies import build_policy, predicts_batches

    env = make_env(REACH, SHORT)
    PPO("MlpPolicy", env, n_steps=16, batch_size=16, policy_kwargs={"net_arch": [16]}, seed=0, device="cpu").save(
        tmp_path / "tiny.zip"
    )
    env.close()
    policy = parse_policy(str(tmp_path / "tiny.zip"))
    # a batched forward pass rounds differently from one observation's: one episode at a time
    assert not predicts_batches(build_policy(policy, env))
    kwargs = {"backend": "kinematic", "max_episode_steps": 40}
    run(tmp_path / "one", REACH, [policy], batch_size=1, episodes=6, env_kwargs=kwargs)
    run(tmp_path / "batch", REACH, [policy], batch_size=4, episodes=6, env_kwargs=kwargs)
    env.close()
    assert records(tmp_path / "batch") == records(tmp_path / "one")


def test_a_policy_without_batches_runs_one_episode_at_a_time(tmp_path):
    run(tmp_path / "one", REACH, [TEST_LAW], batch_size=1, episodes=3)
    run(tmp_path / "batch", REACH, [TEST_LAW], batch_size=3, episodes=3)
    assert records(tmp_path / "batch") == records(tmp_path / "one")


def test_an_interrupted_batch_keeps_its_finished_episodes_and_resumes(tmp_path, monkeypatch):
    run(tmp_path / "whole", REACH, [PINV], batch_size=3)
    whole_batch = batched.run_batch

    def interrupted(*args, **kwargs):
        for count, result in enumerate(whole_batch(*args, **kwargs)):
            if count == 5:
                raise KeyboardInterrupt
            yield result

    monkeypatch.setattr(batched, "run_batch", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path / "resumed", REACH, [PINV], batch_size=3)
    # episodes are logged in suite order: those that ended before an earlier one wait for it
    kept = records(tmp_path / "resumed")
    assert 0 < len(kept) < 7
    assert kept == {key: line for key, line in records(tmp_path / "whole").items() if key in kept}
    monkeypatch.setattr(batched, "run_batch", whole_batch)
    run(tmp_path / "resumed", REACH, [PINV], batch_size=3)
    resumed = JsonLines(tmp_path / "resumed" / EPISODES_FILE).read()
    assert len(resumed) == 7
    assert records(tmp_path / "resumed") == records(tmp_path / "whole")
    # the interrupted command stores no timing; the one that resumed counts the episodes it ran
    interrupted, resuming = read_json(tmp_path / "resumed" / "run.json")["commands"]
    assert "timing" not in interrupted
    assert resuming["timing"]["episodes_run"] == 7 - len(kept)


@pytest.mark.parametrize("value", ["0", "-2", "two", "1.5"])
def test_a_bad_batch_size_is_refused_by_the_parser(capsys, tmp_path, value):
    with pytest.raises(SystemExit) as exit_info:
        main(["--policy", "pinv", "--batch-size", value, "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--batch-size" in err and "positive integer" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value", [0, -1, True, 2.0])
def test_a_bad_batch_size_is_refused_by_evaluate(tmp_path, value):
    with pytest.raises(ValueError, match="batch_size must be a positive integer"):
        run(tmp_path, REACH, [PINV], batch_size=value)
    assert not (tmp_path / EPISODES_FILE).exists()
