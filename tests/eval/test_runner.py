import math

import pytest

from mobman.eval.policies import PolicyError, PolicySpec, parse_policy
from mobman.eval.runner import EPISODES_FILE, ResultsConflictError, evaluate
from mobman.eval.storage import JsonLines, read_json

ENV = "mobman/Reach3R-v0"
KINEMATIC = {"backend": "kinematic"}
HYBRID, PINV = parse_policy("hybrid"), parse_policy("pinv")
TEST_LAW = PolicySpec("test-pinv", "factory", "tests.eval.reference_policies:make_pinv")


def lines(out):
    return JsonLines(out / EPISODES_FILE).read()


def test_every_policy_runs_the_same_starts_and_gets_every_metric(tmp_path):
    summary = evaluate(ENV, [HYBRID, PINV, TEST_LAW], 4, tmp_path, seed=2, env_kwargs=KINEMATIC, workers=1,
                       progress=False)
    recorded = lines(tmp_path)
    assert len(recorded) == 12
    seeds = {p: [line["seed"] for line in recorded if line["policy"] == p] for p in ("hybrid", "pinv", "test-pinv")}
    assert seeds["hybrid"] == seeds["pinv"] == seeds["test-pinv"]
    hybrid = summary["policies"]["hybrid"]
    assert hybrid["success_rate"]["n"] == 4
    assert set(summary["metrics"]) <= set(hybrid["aggregates"])
    assert "paired_vs_reference" in summary["policies"]["pinv"] and "paired_vs_reference" not in hybrid
    assert all(math.isnan(line["switches"] if line["switches"] is not None else math.nan)
               for line in recorded if line["policy"] == "pinv")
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
        evaluate(ENV, [PINV], 2, tmp_path, seed=0, env_kwargs={"backend": "kinematic", "rho": 4.0}, workers=1,
                 progress=False)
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
        evaluate(ENV, [parse_policy(str(tmp_path))], 1, tmp_path / "out", env_kwargs=KINEMATIC, workers=1,
                 progress=False)
    assert not (tmp_path / "out").exists()
