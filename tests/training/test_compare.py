"""The comparison script creates, resumes or keeps each run, and hands every run directory to mobman-eval."""

from __future__ import annotations

import json

import pytest

from mobman.training import compare, runs
from tests.training.helpers import fast_settings, train_fast


def test_train_command_creates_resumes_or_keeps_a_run(tmp_path):
    args = compare.build_parser().parse_args(["--timesteps", "64", "--env-kwargs", "backend=kinematic"])
    run_dir = tmp_path / "ppo_seed0"
    command = compare.train_command("ppo", 0, run_dir, args)
    assert command[1:3] == ["-m", "mobman.training"]
    assert command[command.index("--algo") + 1] == "ppo" and command[command.index("--timesteps") + 1] == "64"
    assert command[command.index("--env-kwargs") + 1] == "backend=kinematic"

    train_fast(fast_settings("ppo", "mobman/Reach3R-v0", run_dir, timesteps=64))
    assert compare.train_command("ppo", 0, run_dir, args) == []

    info = json.loads((run_dir / runs.RUN_FILE).read_text())
    runs.atomic_write_json(run_dir / runs.RUN_FILE, {**info, "status": "running"})
    assert compare.train_command("ppo", 0, run_dir, args)[-4:] == ["--resume", str(run_dir), "--timesteps", "64"]


def test_vec_env_is_passed_to_new_runs_only_when_given(tmp_path):
    parser = compare.build_parser()
    plain = compare.train_command("ppo", 1, tmp_path / "ppo_seed1", parser.parse_args([]))
    assert "--vec-env" not in plain and plain[plain.index("--seed") + 1] == "1"
    chosen = compare.train_command("ppo", 1, tmp_path / "ppo_seed1", parser.parse_args(["--vec-env", "subproc"]))
    assert chosen[chosen.index("--vec-env") + 1] == "subproc"


def test_report_flags_reach_the_evaluation_command_only_when_given(tmp_path):
    parser = compare.build_parser()
    runs_ = [tmp_path / "sac_seed0", tmp_path / "tqc_seed0"]
    plain = compare.evaluation_command(runs_, runs_[1:], tmp_path / "eval", parser.parse_args(["--no-progress-bar"]))
    assert "--no-report" not in plain and "--no-animation" not in plain and plain[-1] == "--no-progress"
    assert plain.count("--stochastic") == 1 and plain[plain.index("--stochastic") + 1] == str(runs_[1])
    assert plain[plain.index("--out") + 1] == str(tmp_path / "eval")
    quiet = parser.parse_args(["--no-report", "--no-animation"])
    command = compare.evaluation_command(runs_, [], tmp_path / "eval", quiet)
    assert command[-2:] == ["--no-report", "--no-animation"] and "--stochastic" not in command


def test_unknown_algorithm_is_refused(capsys, tmp_path):
    assert compare.main(["--algos", "ppo", "a3c", "--out", str(tmp_path)]) == 2
    assert "unknown algorithm 'a3c'" in capsys.readouterr().err


def _row(algo, seed, success, requested=300_000):
    return {"algo": algo, "seed": seed, "success": success, "steps": requested + 17, "requested_steps": requested}


def test_target_verdicts_count_seeds_and_the_mean_shortfall():
    rows = [_row("ppo", s, v, 2_000_000) for s, v in enumerate((0.855, 0.97, 0.925))]
    rows += [_row("sac", s, v) for s, v in enumerate((0.835, 0.835, 0.88))]
    rows += [_row("td3", 0, 0.51), _row("tqc", 0, 0.95, requested=600_000)]
    ppo, sac, td3, tqc = compare.target_verdicts(rows)
    assert (ppo["met"], ppo["shortfall"], ppo["seeds"]) == (2, 0.0, 3)
    assert (sac["met"], sac["shortfall"]) == (0, 5.0) and sac["mean_success"] == pytest.approx(0.85)
    assert td3["target"] is None and td3["met"] is None
    # asked for more steps than the budget: no verdict, however high the success
    assert (tqc["met"], tqc["shortfall"]) == (0, None)
    text = compare.format_results([], [ppo, sac, td3, tqc])
    assert "met by 2, met by the mean" in text and "mean short by 5.0 points" in text and "not comparable" in text


def test_no_train_scores_finished_runs_only_and_stores_the_table(tmp_path, capsys):
    """Also with --stochastic: each run is scored twice, and each way gets its own row and verdict."""
    finished = tmp_path / "runs" / "sac_seed0"
    train_fast(fast_settings("sac", "mobman/Reach3R-v0", finished, timesteps=160))
    train_fast(fast_settings("td3", "mobman/Reach3R-v0", tmp_path / "runs" / "td3_seed0", timesteps=160))
    argv = ["--algos", "sac", "td3", "ppo", "--seeds", "1", "--env-kwargs", "backend=kinematic", "max_episode_steps=20"]
    argv += ["--controllers", "hybrid", "--episodes", "3", "--out", str(tmp_path), "--no-train", "--no-progress-bar"]
    argv += ["--stochastic", "--no-animation"]
    assert compare.main(argv) == 0
    out = capsys.readouterr().out
    assert "ppo seed 0: not trained or not finished, left out" in out
    assert not (tmp_path / "runs" / "ppo_seed0").exists()
    log = json.loads((tmp_path / "compare.json").read_text())
    row, sampled, td3 = log["results"]  # a TD3 policy is deterministic: scored once
    assert (td3["algo"], td3["actions"]) == ("td3", "mode")
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    assert row["label"] == "sb3:sac_seed0" and row["steps"] == 160 and row["requested_steps"] == 160
    assert row["success"] == summary["policies"]["sb3:sac_seed0"]["success_rate"]["value"]
    assert (sampled["label"], sampled["actions"], row["actions"]) == ("sb3:sac_seed0:sampled", "sampled", "mode")
    assert sampled["success"] == summary["policies"]["sb3:sac_seed0:sampled"]["success_rate"]["value"]
    assert [(v["algo"], v["actions"]) for v in log["targets"]] == [("sac", "mode"), ("sac", "sampled"), ("td3", "mode")]
    assert all(v["shortfall"] is not None for v in log["targets"][:2])
    assert "sac       0 mode            160" in out and "sac       0 sampled         160" in out
    assert "sac (sampled actions): mean success" in out
    assert (tmp_path / "eval" / "report.md").is_file() and not list((tmp_path / "eval").rglob("*.gif"))


def test_parallel_runs_train_at_once_each_with_its_own_log(tmp_path, capsys):
    argv = ["--algos", "sac", "td3", "--seeds", "1", "--timesteps", "64", "--parallel", "2"]
    argv += ["--env-kwargs", "backend=kinematic", "max_episode_steps=20", "--eval-freq", "0"]
    argv += ["--controllers", "hybrid", "--episodes", "2", "--out", str(tmp_path), "--no-progress-bar", "--no-report"]
    assert compare.main(argv) == 0
    out = capsys.readouterr().out
    for name in ("sac_seed0", "td3_seed0"):
        info = json.loads((tmp_path / "runs" / name / runs.RUN_FILE).read_text())
        assert info["status"] == "finished" and info["num_timesteps"] == 64
        assert f"output in {tmp_path / 'logs' / name}.log" in out
        assert "run directory" in (tmp_path / "logs" / f"{name}.log").read_text()
    log = json.loads((tmp_path / "compare.json").read_text())
    assert [(r["algo"], r["seed"]) for r in log["runs"]] == [("sac", 0), ("td3", 0)]
    assert all(r["seconds"] > 0 for r in log["runs"]) and len(log["results"]) == 2
    assert "--no-report" in log["eval_command"] and not (tmp_path / "eval" / "report.md").exists()


def test_a_failed_run_stops_the_next_from_starting(tmp_path, capsys):
    blocked = tmp_path / "runs" / "td3_seed0"
    blocked.mkdir(parents=True)
    (blocked / "notes.txt").write_text("not a run")
    argv = ["--algos", "td3", "sac", "--seeds", "1", "--timesteps", "64", "--env-kwargs", "backend=kinematic"]
    argv += ["--out", str(tmp_path), "--no-progress-bar"]
    assert compare.main(argv) == 2
    assert "training td3 seed 0 failed (2)" in capsys.readouterr().err
    assert not (tmp_path / "runs" / "sac_seed0").exists() and not (tmp_path / "eval").exists()
