"""The whole-command harness benchmark: a tiny run times every configuration and checks their records agree."""

from __future__ import annotations

from mobman.eval.storage import read_json
from tests.benchmark_scripts import load_benchmark


def test_tiny_run_times_each_configuration_and_writes_the_figures(tmp_path, capsys):
    benchmark = load_benchmark("harness")
    out = tmp_path / "harness.json"
    arguments = ["--policy", "pinv", "--episodes", "20", "--repeats", "1", "--workers", "2", "--no-peer"]
    assert benchmark.main([*arguments, "--json", str(out)]) == 0
    figures = read_json(out)
    assert figures["episodes"] == 20 and set(figures["rows"]) == {"batched", "batched, 2 workers"}
    for row in figures["rows"].values():
        assert row["fastest_s"] <= row["median_s"] and 0.0 < row["episode_phase_median_s"] < row["median_s"]
    printed = capsys.readouterr().out
    assert "batched, 2 workers" in printed and "20 episodes" in printed
    assert "nan" not in printed  # without the peer there is no ratio to print


def test_bad_counts_are_refused_naming_the_option(capsys):
    benchmark = load_benchmark("harness")
    for arguments, message in ((["--episodes", "0"], "--episodes"), (["--workers", "0"], "--workers")):
        try:
            benchmark.main(arguments)
        except SystemExit as stop:
            assert stop.code == 2
        assert message in capsys.readouterr().err
