import math
import time

import numpy as np
import pytest

from mobman.eval.policies import PolicyError, PolicySpec, parse_policy
from mobman.eval.results import EPISODES_FILE, ResultsConflictError
from mobman.eval.runner import evaluate
from mobman.eval.storage import JsonLines, read_json
from mobman.eval.summary import write_summary

ENV = "mobman/Reach3R-v0"
KINEMATIC = {"backend": "kinematic"}
HYBRID, PINV = parse_policy("hybrid"), parse_policy("pinv")
TEST_LAW = PolicySpec("test-pinv", "factory", "tests.eval.reference_policies:make_pinv")


def lines(out):
    return JsonLines(out / EPISODES_FILE).read()


def test_every_policy_runs_the_same_starts_and_gets_every_metric(tmp_path):
    summary = evaluate(
        ENV, [HYBRID, PINV, TEST_LAW], 4, tmp_path, seed=2, env_kwargs=KINEMATIC, workers=1, progress=False
    )
    recorded = lines(tmp_path)
    assert len(recorded) == 12
    seeds = {p: [line["seed"] for line in recorded if line["policy"] == p] for p in ("hybrid", "pinv", "test-pinv")}
    assert seeds["hybrid"] == seeds["pinv"] == seeds["test-pinv"]
    hybrid = summary["policies"]["hybrid"]
    assert hybrid["success_rate"]["n"] == 4
    assert set(summary["metrics"]) <= set(hybrid["aggregates"])
    assert "paired_vs_reference" in summary["policies"]["pinv"] and "paired_vs_reference" not in hybrid
    assert all(
        math.isnan(line["switches"] if line["switches"] is not None else math.nan)
        for line in recorded
        if line["policy"] == "pinv"
    )
    assert all(line["switches"] is not None for line in recorded if line["policy"] == "hybrid")
    assert (tmp_path / "traces" / "hybrid-00000.json").exists()
    run = read_json(tmp_path / "run.json")
    assert run["commands"][0]["versions"]["gymnasium"]


def test_resume_skips_recorded_episodes_and_extends_the_suite(tmp_path):
    evaluate(ENV, [PINV], 3, tmp_path, seed=0, env_kwargs=KINEMATIC, workers=1, progress=False)
    first = lines(tmp_path)
    # an interrupted run: the last line half written
    data = (tmp_path / EPISODES_FILE).read_bytes()
    (tmp_path / EPISODES_FILE).write_bytes(data[: data.rfind(b"\n", 0, len(data) - 1) + 10])
    evaluate(ENV, [PINV], 5, tmp_path, seed=0, env_kwargs=KINEMATIC, workers=1, progress=False)
    second = lines(tmp_path)
    assert [line["episode"] for line in second] == [0, 1, 2, 3, 4]
    assert second[:2] == first[:2]
    # the summary the resumed run computed from what it holds (lines read at its start, lines it wrote) is the
    # one its folder gives when read back
    written = (tmp_path / "summary.json").read_bytes()
    write_summary(tmp_path)
    assert (tmp_path / "summary.json").read_bytes() == written
    evaluate(ENV, [PINV], 5, tmp_path, seed=0, env_kwargs=KINEMATIC, workers=1, progress=False)
    assert lines(tmp_path) == second


def test_worker_processes_give_the_same_metrics_as_one_process(tmp_path):
    evaluate(ENV, [HYBRID], 6, tmp_path / "one", seed=4, env_kwargs=KINEMATIC, workers=1, progress=False)
    evaluate(ENV, [HYBRID], 6, tmp_path / "two", seed=4, env_kwargs=KINEMATIC, workers=2, progress=False)

    def by_episode(out):
        return {line["episode"]: {k: v for k, v in line.items() if k != "us_per_action"} for line in lines(out)}

    assert by_episode(tmp_path / "one") == by_episode(tmp_path / "two")


def test_a_folder_of_another_suite_or_configuration_is_refused(tmp_path):
    evaluate(ENV, [PINV], 2, tmp_path, seed=0, env_kwargs=KINEMATIC, workers=1, progress=False)
    with pytest.raises(ResultsConflictError, match="different suite"):
        evaluate(ENV, [PINV], 2, tmp_path, seed=1, env_kwargs=KINEMATIC, workers=1, progress=False)
    with pytest.raises(ResultsConflictError, match="env kwargs"):
        evaluate(
            ENV, [PINV], 2, tmp_path, seed=0, env_kwargs={"backend": "kinematic", "rho": 4.0}, workers=1, progress=False
        )
    with pytest.raises(ResultsConflictError, match="env"):
        evaluate("mobman/ReachRPR-v0", [PINV], 2, tmp_path, seed=0, env_kwargs=KINEMATIC, workers=1, progress=False)


def test_bad_library_input_raises_value_errors_naming_the_value(tmp_path):
    with pytest.raises(ValueError, match="-3"):
        evaluate(ENV, [PINV], -3, tmp_path, env_kwargs=KINEMATIC, workers=1, progress=False)
    with pytest.raises(ValueError, match="mobman/Nope-v0"):
        evaluate("mobman/Nope-v0", [PINV], 1, tmp_path, env_kwargs=KINEMATIC, workers=1, progress=False)
    with pytest.raises(ValueError, match="reference 'dls'"):
        evaluate(ENV, [PINV], 1, tmp_path, env_kwargs=KINEMATIC, workers=1, progress=False, reference="dls")
    with pytest.raises(PolicyError, match="unknown policy 'nope'"):
        parse_policy("nope")
    with pytest.raises(PolicyError, match="holds no saved model"):
        evaluate(
            ENV, [parse_policy(str(tmp_path))], 1, tmp_path / "out", env_kwargs=KINEMATIC, workers=1, progress=False
        )
    assert not (tmp_path / "out").exists()


PATH_ENV = "mobman/PathFollow3R-v0"


def test_a_recorded_path_episode_holds_exactly_what_the_env_reported():
    from mobman.envs.ids import make_env
    from mobman.eval.policies import build_policy
    from mobman.eval.runner import run_episode
    from mobman.eval.suite import generate_suite

    condition = generate_suite(PATH_ENV, 1, seed=0).conditions[0]
    env = make_env(PATH_ENV, {**KINEMATIC, "max_episode_steps": 120})
    policy = build_policy(HYBRID, env)
    record = run_episode(env, policy, condition, trace=True)
    # the same episode by hand, keeping every info
    observation, info = env.reset(seed=condition.seed, options=condition.reset_options())
    path = env.unwrapped.render_state()["path"].copy()
    infos, state, start = [info], None, True
    while True:
        action, state = policy.predict(observation, state=state, episode_start=np.array([start]))
        start = False
        observation, _, terminated, truncated, info = env.step(action)
        infos.append(info)
        if terminated or truncated:
            break
    env.close()
    assert record.steps == len(infos) - 1 == 120 and record.path_following
    for name, series in (
        ("distance", record.distance),
        ("path_rate", record.path_rate),
        ("path_progress", record.path_progress),
        ("time", record.time),
    ):
        np.testing.assert_array_equal(series, [i[name] for i in infos], err_msg=name)
    np.testing.assert_array_equal(record.ee_pos, [i["ee_pos"] for i in infos])
    np.testing.assert_array_equal(record.q, [i["q"] for i in infos])
    np.testing.assert_array_equal(record.path, path)
    assert record.actions.shape == (120, 2 + 3 + 1)  # v, omega, q1..q3 and the path rate


def test_a_path_suite_scores_every_policy_with_the_path_metrics(tmp_path):
    env_kwargs = {**KINEMATIC, "max_episode_steps": 100}
    summary = evaluate(PATH_ENV, [HYBRID, PINV], 2, tmp_path, seed=0, env_kwargs=env_kwargs, workers=1, progress=False)
    path_keys = [
        "rms_tracking_error",
        "max_tracking_error",
        "share_path_held",
        "time_to_complete",
        "final_path_progress",
    ]
    assert all(key in summary["metrics"] for key in path_keys)
    assert all(key in summary["policies"]["pinv"]["paired_vs_reference"] for key in path_keys)
    trace = read_json(tmp_path / "traces" / "hybrid-00000.json")
    line = next(line for line in lines(tmp_path) if line["policy"] == "hybrid" and line["episode"] == 0)
    rates = np.array(trace["path_rate"][1:])
    assert line["share_path_held"] == pytest.approx(float(np.mean(rates == 0.0)))
    assert line["final_path_progress"] == trace["path_progress"][-1]
    assert len(trace["path"]) > 2 and len(trace["path"][0]) == 2


class SleepingPolicy:
    """Zero actions after a sleep: wall time per call far above its CPU time."""

    def __init__(self, env, seconds):
        self.action = np.zeros(env.action_space.shape, dtype=np.float32)
        self.seconds = seconds

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        time.sleep(self.seconds)
        return self.action, state


def test_us_per_action_counts_the_cpu_time_of_predict_not_time_spent_off_the_cpu():
    from mobman.envs.ids import make_env
    from mobman.eval.metrics import MetricContext, episode_metrics
    from mobman.eval.runner import run_episode
    from mobman.eval.suite import generate_suite

    env = make_env(ENV, {**KINEMATIC, "max_episode_steps": 10})
    condition = generate_suite(ENV, 1, seed=0).conditions[0]
    record = run_episode(env, SleepingPolicy(env, 0.02), condition)
    metrics = episode_metrics(record, MetricContext.from_env(env))
    env.close()
    assert record.steps == 10
    # each call slept 20 ms off the CPU; its CPU time is a small fraction of that
    assert metrics["us_per_action"] < 5000.0
