"""Nothing is lost: a run killed with SIGKILL resumes from its last checkpoint with counters, schedules and logs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from mobman.training import checkpoint, runs
from mobman.training.experiment import Options, open_run
from mobman.training.runs import load_policy
from tests.training.helpers import fast_settings, train_fast, wait_for_checkpoint

TOTAL = 6144
COMMAND = [
    "--algo", "ppo", "--env", "mobman/Reach3R-v0",
    "--env-kwargs", "backend=kinematic", "max_episode_steps=50",
    "--timesteps", str(TOTAL), "--n-envs", "2", "--vec-env", "subproc",
    "--save-freq", "512", "--eval-freq", "0", "--torch-threads", "1", "--no-progress-bar", "-v", "0",
    "--hyperparams", "n_steps=128", "batch_size=64", "n_epochs=2", "policy_kwargs=dict(net_arch=[32, 32])",
]  # fmt: skip


def _tensorboard_scalars(run_dir, tag):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    folders = sorted((run_dir / runs.TENSORBOARD).iterdir())
    accumulator = EventAccumulator(str(folders[0]))
    accumulator.Reload()
    return [folder.name for folder in folders], accumulator.Scalars(tag)


def test_sigkill_then_resume_continues_counter_schedule_and_tensorboard_run(tmp_path):
    run_dir = tmp_path / "run"
    process = subprocess.Popen(
        [sys.executable, "-m", "mobman.training", *COMMAND, "--out", str(run_dir)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        wait_for_checkpoint(run_dir, process, min_steps=1024)
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=30)
    finally:
        # The env worker processes of the killed run are in its process group.
        try:
            os.killpg(process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert process.returncode == -signal.SIGKILL
    assert json.loads((run_dir / runs.RUN_FILE).read_text())["status"] == "running"
    killed_at = json.loads((run_dir / runs.CHECKPOINTS / runs.LATEST).read_text())["num_timesteps"]
    assert 1024 <= killed_at < TOTAL
    assert runs.latest_checkpoint(run_dir) is not None

    resumed = subprocess.run(
        [sys.executable, "-m", "mobman.training", "--resume", str(run_dir), "--no-progress-bar", "-v", "0"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stderr
    info = json.loads((run_dir / runs.RUN_FILE).read_text())
    assert info["status"] == "finished" and info["num_timesteps"] == TOTAL
    commands = (run_dir / "command.txt").read_text().splitlines()
    assert len(commands) == 2 and commands[1].endswith(f"--resume {run_dir} --no-progress-bar -v 0")

    folders, learning_rate = _tensorboard_scalars(run_dir, "train/learning_rate")
    assert folders == ["PPO_1"]
    steps = np.array([event.step for event in learning_rate])
    values = np.array([event.value for event in learning_rate])
    assert steps.max() == TOTAL and steps.min() < killed_at
    after = steps > killed_at
    assert after.any() and steps[after].min() > killed_at  # the counter did not restart at 0
    # lin_3e-4 continues: the rate logged at step s is 3e-4 * (1 - (s - rollout) / TOTAL) throughout.
    order = np.argsort(steps, kind="stable")
    np.testing.assert_allclose(values[order], 3e-4 * (1.0 - (steps[order] - 256) / TOTAL), rtol=1e-4)

    policy = load_policy(run_dir, "mobman/Reach3R-v0")
    assert policy.model.num_timesteps == TOTAL


def test_off_policy_resume_keeps_replay_buffer_and_rng_states(tmp_path):
    run_dir = tmp_path / "sac"
    model = train_fast(fast_settings("sac", "mobman/Reach3R-v0", run_dir, timesteps=400, save_freq=200))
    assert model.replay_buffer.pos == 400
    folder = runs.latest_checkpoint(run_dir)
    saved = checkpoint.load_rng_states(folder)

    experiment = open_run(run_dir, timesteps=600, options=Options(progress_bar=False, verbose=0, torch_threads=1))
    restored = experiment._restored_model(folder, runs.read_json(folder / runs.STATE_FILE))
    assert restored.num_timesteps == 400 and restored.replay_buffer.pos == 400
    np.testing.assert_array_equal(restored.replay_buffer.observations[:400], model.replay_buffer.observations[:400])
    generator = restored.get_env().get_attr("np_random")[0]
    assert generator.bit_generator.state == saved["envs"][0].bit_generator.state
    restored.get_env().close()

    resumed = experiment.train(resume=True)
    assert resumed.num_timesteps == 600 and resumed.replay_buffer.pos == 600
    assert json.loads((run_dir / runs.RUN_FILE).read_text())["n_timesteps"] == 600


LONG_COMMAND = [
    "--algo", "ppo", "--env", "mobman/Reach3R-v0",
    "--env-kwargs", "backend=kinematic", "max_episode_steps=50",
    "--timesteps", "1000000", "--n-envs", "2", "--save-freq", "0", "--eval-freq", "0",
    "--torch-threads", "1", "--no-progress-bar", "-v", "0",
    "--hyperparams", "n_steps=128", "batch_size=64", "n_epochs=2", "policy_kwargs=dict(net_arch=[32, 32])",
]  # fmt: skip


def _start_long_run(run_dir, vec_env):
    return subprocess.Popen(
        [sys.executable, "-m", "mobman.training", *LONG_COMMAND, "--vec-env", vec_env, "--out", str(run_dir)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _wait_until_training(run_dir, process, timeout=120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert process is None or process.poll() is None, process.stderr.read()
        try:
            if json.loads((run_dir / runs.RUN_FILE).read_text())["status"] == "running":
                return
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.05)
    raise AssertionError(f"training did not start within {timeout} s")


def _main(argv):
    """``mobman-train`` in this process (a second process beside the one started), with its stderr."""
    import contextlib
    import io

    from mobman.training.cli import main

    stream = io.StringIO()
    with contextlib.redirect_stderr(stream):
        status = main(argv)
    return status, stream.getvalue()


def _kill_group(process):
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait(timeout=30)


def test_sigint_checkpoints_at_a_rollout_start_and_the_resume_continues_from_there(tmp_path):
    """SIGINT while training loses no trained step: the checkpoint is taken at the next rollout start."""
    import threading

    from mobman.training.experiment import prepare_run

    run_dir = tmp_path / "run"
    options = Options(progress_bar=False, verbose=0, torch_threads=1)
    settings = fast_settings("ppo", "mobman/Reach3R-v0", run_dir, timesteps=1_000_000, n_envs=2)
    settings.hyperparams = {**settings.hyperparams, "n_steps": 128}
    experiment = prepare_run(settings, options)

    def interrupt_once_training() -> None:
        _wait_until_training(run_dir, None)
        time.sleep(1.0)
        os.kill(os.getpid(), signal.SIGINT)

    sender = threading.Thread(target=interrupt_once_training)
    sender.start()
    try:
        experiment.train()
        raise AssertionError("training was not interrupted")
    except KeyboardInterrupt:
        pass
    finally:
        sender.join()
    info = json.loads((run_dir / runs.RUN_FILE).read_text())
    folder = runs.latest_checkpoint(run_dir)
    steps = runs.read_json(folder / runs.STATE_FILE)["num_timesteps"]
    assert experiment.stopped_at == folder
    assert info["status"] == "interrupted" and info["num_timesteps"] == steps
    assert steps > 0 and steps % (128 * 2) == 0  # a rollout boundary, not mid-rollout
    assert info["training_seconds"] >= 1.0  # the interrupted session's time counts: it was spent

    began = time.perf_counter()
    model = open_run(run_dir, timesteps=steps + 256, options=options).train()
    resumed = time.perf_counter() - began
    assert model.num_timesteps == steps + 256 and model._num_timesteps_at_start == steps
    final = json.loads((run_dir / runs.RUN_FILE).read_text())
    assert final["status"] == "finished"
    # every session's wall time adds up: the first one's, and the resumed one's within its own call
    assert info["training_seconds"] < final["training_seconds"] <= info["training_seconds"] + resumed


def test_a_second_trainer_of_the_same_run_is_refused_and_a_killed_holder_leaves_no_lock(tmp_path):
    from mobman.eval.storage import exclusive_lock

    run_dir = tmp_path / "run"
    holder = _start_long_run(run_dir, "dummy")
    try:
        _wait_until_training(run_dir, holder)
        for argv in (["--resume", str(run_dir)], [*LONG_COMMAND, "--vec-env", "dummy", "--out", str(run_dir)]):
            status, err = _main(argv)
            assert status == 2, err
            assert f"run directory '{run_dir}' is in use by another process" in err
            assert f"pid {holder.pid}" in err and "Traceback" not in err
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait(timeout=30)
    finally:
        _kill_group(holder)
    with exclusive_lock(run_dir, "run directory"):
        pass
    experiment = open_run(run_dir, options=Options(progress_bar=False, verbose=0))
    experiment.close()


def test_timesteps_below_the_steps_done_is_refused_and_changes_nothing(capsys, tmp_path):
    from mobman.training.cli import main

    run_dir = tmp_path / "run"
    train_fast(fast_settings("ppo", "mobman/Reach3R-v0", run_dir, timesteps=192, save_freq=64))
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file() and p.name != ".lock"}
    assert main(["--resume", str(run_dir), "--timesteps", "100", "--no-progress-bar"]) == 2
    err = capsys.readouterr().err
    assert "has trained 192 steps already" in err and "--timesteps 100 is below that" in err
    assert "Traceback" not in err
    after = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file() and p.name != ".lock"}
    assert after == before
    assert main(["--resume", str(run_dir), "--no-progress-bar"]) == 2
    assert "has finished its 192 steps" in capsys.readouterr().err
