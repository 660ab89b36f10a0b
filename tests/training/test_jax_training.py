"""``--framework jax``: SBX runs go through the same run directories, checkpoints, evaluation and scoring as torch."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from mobman.training import checkpoint, runs
from mobman.training.experiment import Options, RunSettings, open_run, prepare_run
from tests.training.conftest import FAST_ENV_KWARGS
from tests.training.helpers import wait_for_checkpoint

# Not imported here: the run applies its XLA settings before JAX's first import.
pytestmark = pytest.mark.skipif(importlib.util.find_spec("sbx") is None, reason="the jax extra is not installed")

ENV_ID = "mobman/Reach3R-v0"
OFF_POLICY = {"learning_starts": 100, "batch_size": 64, "buffer_size": 2000}

#: Small networks and early updates for each SBX algorithm (SBX's policy_kwargs, e.g. CrossQ's pi/qf split).
JAX_FAST_HYPERPARAMS = {
    "ppo": {"n_steps": 64, "batch_size": 64, "n_epochs": 2, "policy_kwargs": "dict(net_arch=[16, 16])"},
    "sac": {**OFF_POLICY, "policy_kwargs": "dict(net_arch=[32, 32])"},
    "td3": {**OFF_POLICY, "policy_kwargs": "dict(net_arch=[16, 16])"},
    "tqc": {
        **OFF_POLICY,
        "policy_kwargs": "dict(net_arch=[16, 16], n_critics=2, n_quantiles=5)",
        "top_quantiles_to_drop_per_net": 1,
    },
    "crossq": {**OFF_POLICY, "policy_kwargs": "dict(net_arch=dict(pi=[16, 16], qf=[32, 32]))"},
}

QUIET = Options(progress_bar=False, verbose=0, torch_threads=1, command="test")


def jax_settings(algo: str, run_dir: Path, timesteps: int, **changes) -> RunSettings:
    settings = RunSettings(
        algo=algo,
        env_id=ENV_ID,
        run_dir=run_dir,
        timesteps=timesteps,
        n_envs=1,
        env_kwargs=dict(FAST_ENV_KWARGS),
        hyperparams=dict(JAX_FAST_HYPERPARAMS[algo]),
        eval_freq=0,
        save_freq=0,
        vec_env="dummy",
        framework="jax",
    )
    for key, value in changes.items():
        setattr(settings, key, value)
    return settings


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory):
    """An SBX SAC run (checkpoints, periodic evaluation, Lagrangian penalty) killed with SIGKILL, then resumed."""
    run_dir = tmp_path_factory.mktemp("jax") / "sac"
    hyperparams = [f"{key}={value}" for key, value in JAX_FAST_HYPERPARAMS["sac"].items()]
    command = [
        sys.executable, "-m", "mobman.training", "--framework", "jax", "--algo", "sac", "--env", ENV_ID,
        "--env-kwargs", *[f"{key}={value}" for key, value in FAST_ENV_KWARGS.items()],
        "--timesteps", "100000", "--save-freq", "100", "--eval-freq", "100", "--eval-episodes", "1",
        "--lagrangian-budget", "0.05", "--lagrangian-interval", "100", "--no-progress-bar", "-v", "0",
        "--hyperparams", *hyperparams, "--out", str(run_dir),
    ]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        killed_at = wait_for_checkpoint(run_dir, process, min_steps=200)
        os.kill(process.pid, signal.SIGKILL)
    finally:
        process.kill()
        process.wait(timeout=30)
    assert json.loads((run_dir / runs.RUN_FILE).read_text())["status"] == "running"
    killed_at = json.loads((run_dir / runs.CHECKPOINTS / runs.LATEST).read_text())["num_timesteps"]
    total = killed_at + 200
    resumed = subprocess.run(
        [sys.executable, "-m", "mobman.training", "--resume", str(run_dir), "--timesteps", str(total)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert resumed.returncode == 0, resumed.stderr
    return run_dir, killed_at, total


def test_a_jax_run_killed_with_sigkill_resumes_and_writes_what_a_torch_run_writes(sac_run):
    run_dir, killed_at, total = sac_run
    info = json.loads((run_dir / runs.RUN_FILE).read_text())
    assert info["framework"] == "jax" and info["status"] == "finished" and info["num_timesteps"] >= total
    assert info["jax_settings"]["JAX_PLATFORMS"] == "cpu"
    assert "intra_op_parallelism_threads=1" in info["jax_settings"]["XLA_FLAGS"]
    assert len((run_dir / "command.txt").read_text().splitlines()) == 2
    versions = yaml.safe_load((run_dir / "versions.yml").read_text())
    assert versions["sbx-rl"] != "not installed" and versions["jax"] != "not installed"
    folder = runs.latest_checkpoint(run_dir)
    assert runs.manifest_problem(folder, runs.CHECKPOINT_REQUIRED) is None
    assert (folder / runs.REPLAY_BUFFER_FILE).is_file()
    state = runs.read_json(folder / runs.STATE_FILE)
    assert state["num_timesteps"] == info["num_timesteps"] and "multipliers" in json.dumps(state["lagrangian"])
    evaluated = list(np.load(run_dir / "evaluations.npz")["timesteps"])
    assert evaluated == sorted(evaluated) and evaluated[0] <= killed_at < evaluated[-1]  # the history carried on
    assert runs.manifest_problem(run_dir / runs.BEST) is None and runs.manifest_problem(run_dir / runs.FINAL) is None
    assert [p.name for p in (run_dir / runs.TENSORBOARD).iterdir()] == ["SAC_1"]  # one TensorBoard run, continued
    config = yaml.safe_load((run_dir / "config.yml").read_text())
    assert config["policy_kwargs"] == "dict(net_arch=[32, 32])"
    assert config["tau"] == 0.02  # from hyperparams/jax/sac.yml


def test_a_checkpoint_keeps_the_jax_keys_and_a_resume_continues_their_streams(sac_run):
    import gymnasium as gym
    import jax

    run_dir, _, total = sac_run
    folder = runs.latest_checkpoint(run_dir)
    saved = checkpoint.load_rng_states(folder)["jax_keys"]
    assert set(saved) == {"model.key", "policy.key", "policy.noise_key"}
    assert not np.array_equal(saved["model.key"], np.asarray(jax.random.PRNGKey(0)))  # not the seed's first key

    experiment = open_run(run_dir, timesteps=total + 100, options=QUIET)
    restored = experiment._restored_model(folder, runs.read_json(folder / runs.STATE_FILE))
    try:
        for name, value in saved.items():
            owner, _, attribute = name.partition(".")
            current = getattr(restored if owner == "model" else restored.policy, attribute)
            np.testing.assert_array_equal(np.asarray(current), value)
        steps = runs.read_json(folder / runs.STATE_FILE)["num_timesteps"]
        # the packaged jax/sac.yml steps 8 native envs: the buffer holds one row per vector step
        assert restored.n_envs == 8 and restored.replay_buffer.pos * restored.n_envs == steps
        assert restored.num_timesteps == steps
        # SB3's load seeds the envs again with the run's seed: the restored generators must survive the first
        # reset, which would otherwise replay the run's first start.
        restored.get_env().reset()
        first_start, _ = gym.make(ENV_ID, **FAST_ENV_KWARGS).reset(seed=0)
        assert not np.allclose(restored.get_env().get_original_obs()[0], first_start)
    finally:
        restored.get_env().close()
        experiment.close()


def test_resuming_with_another_framework_is_refused_and_changes_nothing(capsys, sac_run):
    from mobman.training.cli import main

    run_dir, _, total = sac_run
    before = (run_dir / runs.RUN_FILE).read_bytes()
    argv = ["--resume", str(run_dir), "--framework", "torch", "--timesteps", str(total + 100), "--no-progress-bar"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "framework='jax', not 'torch'" in err and "Traceback" not in err
    assert (run_dir / runs.RUN_FILE).read_bytes() == before


def test_mobman_eval_scores_a_jax_run_with_sampled_actions_reproducible_per_episode(sac_run):
    import gymnasium as gym
    from sbx import SAC

    from mobman.training.runs import load_policy

    run_dir, _, total = sac_run
    env = gym.make(ENV_ID, **FAST_ENV_KWARGS)
    observation, _ = env.reset(seed=3)
    policy = load_policy(run_dir, ENV_ID, env=env)
    assert isinstance(policy.model, SAC) and policy.framework == "jax" and policy.model.num_timesteps >= total
    action, _ = policy.predict(observation)
    assert policy.action_space.contains(action.astype(np.float32))

    sampled = load_policy(run_dir, ENV_ID, sample_actions=True, env=env)
    key_before = np.asarray(sampled.model.policy.key)
    first = [sampled.predict(observation, episode_start=np.array([i == 0]))[0] for i in range(3)]
    again = [sampled.predict(observation, episode_start=np.array([i == 0]))[0] for i in range(3)]
    np.testing.assert_array_equal(np.array(first), np.array(again))
    assert not np.array_equal(first[0], first[1])  # draws, not the mode
    np.testing.assert_array_equal(np.asarray(sampled.model.policy.key), key_before)  # the model's own key untouched
    # a batch draws, row by row, what each episode draws alone
    observations = np.stack([env.reset(seed=seed)[0] for seed in range(3)])
    batch, _ = sampled.predict(observations, episode_start=np.ones(3, dtype=bool))
    for row in range(3):
        alone, _ = load_policy(run_dir, ENV_ID, sample_actions=True, env=env).predict(observations[row])
        np.testing.assert_allclose(batch[row], alone, atol=1e-6)
    # and the draws follow SBX's own sampling
    draws, ours, state = 2000, [], None
    for step in range(draws):
        action, state = sampled.predict(observation, state=state, episode_start=np.array([step == 0]))
        ours.append(action)
    batch = sampled.normalize_obs(np.repeat(observation[None], draws, axis=0))
    theirs, _ = sampled.model.predict(batch, deterministic=False)
    ours, spread = np.array(ours), theirs.std(axis=0)
    assert spread.min() > 1e-3
    np.testing.assert_allclose(ours.mean(axis=0), theirs.mean(axis=0), atol=float(6 * spread.max() / np.sqrt(draws)))
    np.testing.assert_allclose(ours.std(axis=0), spread, rtol=0.12)
    env.close()


def test_the_failure_probe_refuses_a_jax_run_naming_the_framework(sac_run):
    from mobman.training.failures import failures

    run_dir, _, _ = sac_run
    with pytest.raises(ValueError, match="framework 'jax'"):
        failures(run_dir, episodes=1)


#: TD3 and CrossQ share SAC's and TQC's off-policy path; their compile time runs only in the full suite.
FULL_SUITE = os.environ.get("MOBMAN_FULL_SUITE") == "1"


@pytest.mark.parametrize("algo", ["ppo", "tqc", *(["td3", "crossq"] if FULL_SUITE else [])])
def test_each_sbx_algorithm_trains_into_a_run_directory(capsys, tmp_path, algo):
    """One update each (compiling it is what costs): the class, its YAML and its SBX policy_kwargs fit together."""
    from mobman.training.cli import main

    run_dir = tmp_path / algo
    settings = jax_settings(algo, run_dir, 60)  # rollouts of 32 (ppo) or 8 steps end at 64
    shorter = {"n_steps": 32, "batch_size": 32} if algo == "ppo" else {"learning_starts": 48, "batch_size": 16}
    shorter.update({} if algo == "ppo" else {"train_freq": 8})
    settings.hyperparams.update(shorter)
    model = prepare_run(settings, QUIET).train()
    assert type(model).__module__.startswith("sbx.")
    info = json.loads((run_dir / runs.RUN_FILE).read_text())
    assert info["framework"] == "jax" and info["status"] == "finished" and info["num_timesteps"] == 64
    assert runs.manifest_problem(runs.latest_checkpoint(run_dir), runs.CHECKPOINT_REQUIRED) is None
    # Past its total by a part of a rollout, the run is finished, not "below" a --timesteps nobody gave.
    assert main(["--resume", str(run_dir), "--no-progress-bar"]) == 2
    err = capsys.readouterr().err
    assert "has finished its 60 steps" in err and "below" not in err


def test_a_jax_policy_pads_its_batches_to_powers_of_two_and_keeps_each_rows_action(sac_run):
    """take_batches: a batch of any size compiles for a few padded sizes, and each row's mode is its own."""
    import gymnasium as gym

    from mobman.training.runs import load_policy
    from mobman.training.sampling import PAD_ROWS

    run_dir, _, _ = sac_run
    env = gym.make(ENV_ID, **FAST_ENV_KWARGS)
    policy = load_policy(run_dir, ENV_ID, env=env)
    observations = np.stack([env.reset(seed=seed)[0] for seed in range(11)])
    policy.take_batches()
    seen = []
    forward = policy.model.predict

    def counting(observation, **kwargs):
        seen.append(len(observation))
        return forward(observation, **kwargs)

    policy.model.predict = counting
    actions = {rows: policy.predict(observations[:rows])[0] for rows in (1, 3, 8, 9, 11)}
    assert seen == [PAD_ROWS, PAD_ROWS, PAD_ROWS, 16, 16]
    for rows, action in actions.items():
        assert action.shape == (rows, *env.action_space.shape)
        np.testing.assert_allclose(action, actions[11][:rows], atol=1e-6)
    env.close()
