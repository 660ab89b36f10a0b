"""Bad command-line input gets a clear message and a non-zero exit status, never a traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest

from mobman.training import cli
from tests.training.helpers import fast_settings, run_main, train_fast

BASE = ["--env", "mobman/Reach3R-v0", "--no-progress-bar", "-v", "0"]


@pytest.mark.parametrize("timesteps", ["0", "-5", "2.5", "many"])
def test_timesteps_must_be_a_positive_integer(capsys, tmp_path, timesteps):
    status, err = run_main(capsys, ["--algo", "ppo", *BASE, "--timesteps", timesteps, "--out", str(tmp_path / "r")])
    assert status == 2
    assert "--timesteps: must be a positive integer" in err and "Traceback" not in err


def test_unknown_algorithm(capsys):
    status, err = run_main(capsys, ["--algo", "dqn", *BASE])
    assert status == 2 and "invalid choice: 'dqn'" in err


def test_unknown_env_id(capsys, tmp_path):
    status, err = run_main(capsys, ["--algo", "ppo", "--env", "mobman/Nope-v0", "--out", str(tmp_path / "r")])
    assert status == 2 and "unknown env id 'mobman/Nope-v0'" in err
    assert not (tmp_path / "r").exists()


def test_unknown_hyperparameter_key(capsys, tmp_path):
    status, err = run_main(capsys, ["--algo", "sac", *BASE, "--hyperparams", "n_step=5", "--out", str(tmp_path / "r")])
    assert status == 2 and "unknown hyper-parameter 'n_step' for sac" in err


def test_env_kwargs_the_env_refuses(capsys, tmp_path):
    status, err = run_main(capsys, ["--algo", "ppo", *BASE, "--env-kwargs", "reward_type=huge", "--out", str(tmp_path)])
    assert status == 2 and "reward_type" in err


def test_output_directory_holding_another_run_is_refused(capsys, tmp_path):
    run_dir = tmp_path / "run"
    train_fast(fast_settings("ppo", "mobman/Reach3R-v0", run_dir, timesteps=64))
    status, err = run_main(capsys, ["--algo", "td3", *BASE, "--timesteps", "100", "--out", str(run_dir)])
    assert status == 2 and "already holds a run (ppo on mobman/Reach3R-v0" in err and "--resume" in err


def test_non_empty_directory_that_is_no_run_is_refused(capsys, tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    status, err = run_main(capsys, ["--algo", "ppo", *BASE, "--timesteps", "100", "--out", str(tmp_path)])
    assert status == 2 and "is not an empty directory" in err


def test_resume_refuses_to_change_the_run_or_a_finished_run(capsys, tmp_path):
    run_dir = tmp_path / "run"
    train_fast(fast_settings("ppo", "mobman/Reach3R-v0", run_dir, timesteps=64))
    status, err = run_main(capsys, ["--resume", str(run_dir), "--seed", "3"])
    assert status == 2 and "--seed cannot be changed on --resume" in err
    status, err = run_main(capsys, ["--resume", str(run_dir), "--algo", "sac"])
    assert status == 2 and "algo='ppo', not 'sac'" in err
    status, err = run_main(capsys, ["--resume", str(run_dir), "--no-progress-bar"])
    assert status == 2 and "has finished its 64 steps" in err
    status, err = run_main(capsys, ["--resume", str(tmp_path / "missing")])
    assert status == 2 and "not a mobman-train run directory" in err


def test_lagrangian_budget_out_of_range(capsys, tmp_path):
    status, err = run_main(capsys, ["--algo", "ppo", *BASE, "--lagrangian-budget", "2", "--out", str(tmp_path / "r")])
    assert status == 2 and "budget must be a number in [0.0, 1.0]" in err


def test_module_entry_point_reports_errors_without_traceback(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "mobman.training", "--algo", "ppo", "--env", "Nope-v9", "--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert "error: unknown env id 'Nope-v9'" in result.stderr and "Traceback" not in result.stderr


def test_hyperparameter_value_the_algorithm_refuses_leaves_no_run_behind(capsys, tmp_path):
    out = tmp_path / "r"
    argv = ["--algo", "ppo", *BASE, "--env-kwargs", "backend=kinematic", "--timesteps", "64", "--out", str(out)]
    status, err = run_main(capsys, [*argv, "--hyperparams", "batch_size=1", "--vec-env", "dummy"])
    assert status == 2 and "PPO refuses these hyper-parameters" in err
    assert not out.exists()


def test_command_lines_answer_help_and_bad_algorithms_without_importing_torch():
    """``--help`` and argument errors come back at once: SB3 and torch load only when a run is built, Ray with --ray."""
    code = (
        "import contextlib, io, sys\n"
        "from mobman.training import cli, cluster, compare, failures, tune\n"
        "for parser in (cli.build_parser(), compare.build_parser()):\n"
        "    with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "        parser.parse_args(['--help'])\n"
        "with contextlib.redirect_stderr(io.StringIO()) as err:\n"
        "    assert compare.main(['--algos', 'a3c']) == 2\n"
        "assert \"unknown algorithm 'a3c'\" in err.getvalue(), err.getvalue()\n"
        "print(sorted(m for m in ('torch', 'stable_baselines3', 'sb3_contrib', 'ray') if m in sys.modules))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


FAST_RUN = [
    "--algo", "ppo", "--env", "mobman/Reach3R-v0", "--env-kwargs", "backend=kinematic", "max_episode_steps=50",
    "--timesteps", "128", "--n-envs", "1", "--vec-env", "dummy", "--eval-freq", "0", "-v", "0",
    "--hyperparams", "n_steps=64", "batch_size=64", "n_epochs=1", "policy_kwargs=dict(net_arch=[16])",
]  # fmt: skip


@pytest.mark.parametrize("override", ["gamma=nan", "gamma=5.0", "n_epochs=ten", "learning_rate=-0.001", "batch_size=0"])
def test_a_bad_hyperparameter_value_is_refused_before_anything_is_written(capsys, tmp_path, override):
    out = tmp_path / "r"
    status, err = run_main(capsys, [*FAST_RUN, "--no-progress-bar", "--hyperparams", override, "--out", str(out)])
    key = override.split("=")[0]
    assert status == 2 and f"hyper-parameter {key!r} must be" in err and "Traceback" not in err
    assert not out.exists()


def test_the_default_progress_bar_trains_a_tiny_run(capsys, tmp_path):
    """No --no-progress-bar: SB3's bar needs tqdm and rich, which must be installed with mobman."""
    import json

    out = tmp_path / "r"
    status, err = run_main(capsys, [*FAST_RUN, "--out", str(out)])
    assert status == 0, err
    assert json.loads((out / "run.json").read_text())["status"] == "finished"


def test_a_run_that_fails_after_its_directory_exists_is_marked_failed_and_the_same_command_retries(
    capsys, tmp_path, monkeypatch
):
    import json

    import stable_baselines3.common.base_class as base_class

    class MissingProgressBar:
        def __init__(self, *args, **kwargs):
            raise ImportError("You must install tqdm and rich in order to use the progress bar callback.")

    out = tmp_path / "r"
    argv = [*FAST_RUN, "--out", str(out)]
    with monkeypatch.context() as patch:
        patch.setattr(base_class, "ProgressBarCallback", MissingProgressBar)
        status, err = run_main(capsys, argv)
    assert status == 1 and "training failed: ImportError: You must install tqdm and rich" in err
    assert "marked failed" in err and "Traceback" not in err
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed" and info["error"].startswith("ImportError: You must install tqdm")

    status, err = run_main(capsys, argv)
    assert status == 0, err
    assert "failed earlier" in err
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "finished" and info["num_timesteps"] == 128 and "error" not in info
    assert len((out / "command.txt").read_text().splitlines()) == 2

    status, err = run_main(capsys, [*FAST_RUN, "--timesteps", "256", "--out", str(out)])
    assert status == 2 and "already holds a run" in err  # a finished run is not taken up by another command


def test_lagrangian_budget_per_info_key_reaches_the_run_settings():
    parser = cli.build_parser()
    args = parser.parse_args(
        [
            "--algo",
            "ppo",
            "--env",
            "mobman/Reach3R-v0",
            "--lagrangian-budget",
            "cost_singularity=0.01,cost_joint_limit=0",
        ]
    )
    settings = cli._settings(args, parser)
    assert settings.lagrangian.budget == {"cost_singularity": 0.01, "cost_joint_limit": 0.0}
    assert (
        cli._settings(
            parser.parse_args(["--algo", "ppo", "--env", "mobman/Reach3R-v0", "--lagrangian-budget", "0.05"]), parser
        ).lagrangian.budget
        == 0.05
    )
