"""The comparison script creates, resumes or keeps each run, and hands every run directory to mobman-eval."""

from __future__ import annotations

import json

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


def test_unknown_algorithm_is_refused(capsys, tmp_path):
    assert compare.main(["--algos", "ppo", "a3c", "--out", str(tmp_path)]) == 2
    assert "unknown algorithm 'a3c'" in capsys.readouterr().err
