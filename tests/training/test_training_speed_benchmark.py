"""The throughput benchmark: it trains with the YAML's settings, overrides included, side by side as
``compare --parallel`` does, and refuses bad keys."""

from __future__ import annotations

import json

from tests.benchmark_scripts import load_benchmark

benchmark = load_benchmark("training_speed")

SMALL = ["--algos", "sac", "--timesteps", "60", "--learning-starts", "20"]


def test_prints_a_rate_for_the_env_and_pendulum(capsys, tmp_path):
    status = benchmark.main(
        [*SMALL, "--env-kwargs", "backend=kinematic", "--hyperparams", "policy_kwargs=dict(net_arch=[8])"]
        + ["--side-by-side", "2", "--json", str(tmp_path / "rates.json")]
    )
    out = capsys.readouterr().out
    assert status == 0
    assert "hyper-parameter overrides {'policy_kwargs': 'dict(net_arch=[8])'}" in out
    assert "1 alone [steps/s]  2 at once [steps/s each]  sum/alone" in out
    row = next(line for line in out.splitlines() if line.startswith("sac "))
    n_envs, env_rate, pendulum_rate, ratio, alone, first, slash, second, gain = row.split()[1:]
    assert slash == "/" and min(float(alone), float(first), float(second)) > 0
    assert abs(float(gain) - (float(first) + float(second)) / float(alone)) < 0.02 * float(gain) + 0.01
    assert n_envs == "1" and float(env_rate) > 0 and float(pendulum_rate) > 0
    assert abs(float(ratio) - float(env_rate) / float(pendulum_rate)) < 0.05 * float(ratio) + 0.01
    stored = json.loads((tmp_path / "rates.json").read_text())
    assert stored["reference_env"] == "Pendulum-v1" and stored["settings"]["timesteps"] == 60
    assert stored["settings"]["side_by_side"] == 2
    (entry,) = stored["rows"]
    assert (entry["algo"], entry["framework"], entry["n_envs"]) == ("sac", "torch", 1)
    assert round(entry["env_steps_per_s"]) == float(env_rate) and round(entry["reference_steps_per_s"]) == float(
        pendulum_rate
    )
    assert round(entry["one_process_steps_per_s"]) == float(alone)
    assert [round(rate) for rate in entry["side_by_side_steps_per_s"]] == [float(first), float(second)]


def test_unknown_hyperparameter_is_refused(capsys):
    status = benchmark.main([*SMALL, "--hyperparams", "n_quantiles=10"])
    err = capsys.readouterr().err
    assert status == 2
    assert "n_quantiles" in err and "Traceback" not in err
