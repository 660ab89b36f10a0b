"""Shared helpers of the training tests."""

from __future__ import annotations

from pathlib import Path

from mobman.training.experiment import Options, RunSettings, prepare_run
from tests.training.conftest import FAST_ENV_KWARGS, FAST_HYPERPARAMS


def fast_settings(algo: str, env_id: str, run_dir: Path, timesteps: int = 300, **changes) -> RunSettings:
    """A run of a few hundred steps with small networks (no evaluation unless asked)."""
    settings = RunSettings(
        algo=algo,
        env_id=env_id,
        run_dir=run_dir,
        timesteps=timesteps,
        n_envs=1,
        env_kwargs=dict(FAST_ENV_KWARGS),
        hyperparams=dict(FAST_HYPERPARAMS[algo]),
        eval_freq=0,
        save_freq=0,
        vec_env="dummy",
    )
    for key, value in changes.items():
        setattr(settings, key, value)
    return settings


def train_fast(settings: RunSettings):
    experiment = prepare_run(settings, Options(progress_bar=False, verbose=0, torch_threads=1, command="test"))
    return experiment.train(resume=False)


def run_main(capsys, argv):
    """``mobman-train``'s exit status for ``argv`` and what it wrote to stderr."""
    from mobman.training.cli import main

    try:
        status = main(argv)
    except SystemExit as exit_:
        status = exit_.code
    return status, capsys.readouterr().err


def wait_for_checkpoint(run_dir, process, min_steps, timeout=300.0):
    """Wait until the run of ``process`` has a checkpoint of at least ``min_steps``; its step count."""
    import json
    import time

    from mobman.training import runs

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert process.poll() is None, (
            process.stderr.read() if process.stderr else "training ended before it could be killed"
        )
        try:
            steps = json.loads((run_dir / runs.CHECKPOINTS / runs.LATEST).read_text())["num_timesteps"]
        except (OSError, ValueError, KeyError):
            steps = 0
        if steps >= min_steps:
            return steps
        time.sleep(0.05)
    raise AssertionError(f"no checkpoint of {min_steps} steps within {timeout} s")
