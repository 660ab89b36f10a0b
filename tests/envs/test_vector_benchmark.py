"""The vector env benchmark script: a tiny run writes every figure (no speed is asserted)."""

from __future__ import annotations

from mobman.eval.storage import read_json
from tests.benchmark_scripts import load_benchmark


def test_tiny_run_writes_positive_rates_under_the_expected_keys(tmp_path, capsys):
    benchmark = load_benchmark("vector_env")
    out = tmp_path / "vector_env.json"
    env_id = "mobman/Reach3R-v0"
    settings = ["--steps", "5", "--repeats", "1", "--sizes", "2", "--ids", env_id, "--min-seconds", "0"]
    assert benchmark.main([*settings, "--no-pymunk", "--no-cold-compile", "--json", str(out)]) == 0
    figures = read_json(out)
    assert set(figures) == {"kinematic", "first_use", "settings", "machine"}
    kinematic = figures["kinematic"]
    assert set(kinematic) == {"cartpole_native", env_id}
    row = kinematic[env_id]
    assert set(row) == {"single", "native", f"sync_{benchmark.SYNC_SIZE}"}  # no floor check at N = 2
    entries = [row["single"], row["native"]["2"], row[f"sync_{benchmark.SYNC_SIZE}"]]
    for entry in entries:
        assert set(entry) == {"rate", "x_single", "reset_share"}
        assert entry["rate"] > 0.0 and entry["x_single"] > 0.0 and 0.0 <= entry["reset_share"] <= 1.0
    assert row["single"]["x_single"] == 1.0
    assert kinematic["cartpole_native"]["2"]["rate"] > 0.0
    assert set(figures["first_use"]) == {"import_envs_s", "import_batched_s", "compile_time_cached_s"}
    assert all(seconds > 0.0 for seconds in figures["first_use"].values())
    assert figures["settings"]["sizes"] == [2] and figures["settings"]["ids"] == [env_id]
    printed = capsys.readouterr().out
    assert "native vector" in printed and "first use in a fresh process" in printed
