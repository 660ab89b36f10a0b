"""A saved SB3 run is scored by the same code as the controllers."""

import json
import shutil

import numpy as np
import pytest

from mobman.eval.cli import main
from mobman.eval.storage import JsonLines
from mobman.training.runs import FINAL, MODEL_FILE, RUN_FILE, RUN_FORMAT

ENV = "mobman/Reach3R-v0"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """An untrained PPO model saved in mobman-train's run layout (what is loaded is real SB3)."""
    from stable_baselines3 import PPO

    from mobman.envs.ids import make_env

    folder = tmp_path_factory.mktemp("ppo-run")
    env = make_env(ENV, {"backend": "kinematic"})
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, seed=0, device="cpu")
    (folder / FINAL).mkdir()
    model.save(folder / FINAL / MODEL_FILE)
    env.close()
    info = {"format": RUN_FORMAT, "algo": "ppo", "env_id": ENV, "env_kwargs": {}, "seed": 0}
    (folder / RUN_FILE).write_text(json.dumps(info))
    return folder


def test_a_saved_run_is_scored_beside_a_controller_on_the_same_starts(capsys, tmp_path, run_dir):
    status = main(
        [
            "--policy",
            "pinv",
            "--policy",
            str(run_dir),
            "--episodes",
            "2",
            "--workers",
            "1",
            "--env-kwargs",
            "backend=kinematic",
            "max_episode_steps=50",
            "--out",
            str(tmp_path),
            "--no-report",
            "--no-progress",
        ]
    )
    assert status == 0, capsys.readouterr().err
    lines = JsonLines(tmp_path / "episodes.jsonl").read()
    agent = [line for line in lines if line["policy"].startswith("sb3:")]
    assert len(agent) == 2 and all(line["switches"] is None for line in agent)
    assert [line["seed"] for line in agent] == [line["seed"] for line in lines if line["policy"] == "pinv"]


def test_a_run_trained_for_another_env_is_refused(capsys, tmp_path, run_dir):
    status = main(
        [
            "--policy",
            str(run_dir),
            "--env",
            "mobman/ReachRPR-v0",
            "--episodes",
            "1",
            "--env-kwargs",
            "backend=kinematic",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert status == 2 and "trained for 'mobman/Reach3R-v0'" in err and "Traceback" not in err


# ------------------------------------------------------------------ checked before anything is unpickled
FAST_EVAL = ["--episodes", "1", "--workers", "1", "--no-report", "--no-progress"]
KINEMATIC = ["--env-kwargs", "backend=kinematic", "max_episode_steps=50"]


def _spaces(**env_kwargs):
    import gymnasium as gym

    env = gym.make(ENV, backend="kinematic", **env_kwargs)
    shapes = env.observation_space.shape, env.action_space.shape
    env.close()
    return shapes


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """A normalised PPO run written by mobman-train (with manifests and spaces in run.json)."""
    from tests.training.conftest import FAST_HYPERPARAMS
    from tests.training.helpers import fast_settings, train_fast

    run = tmp_path_factory.mktemp("trained") / "run"
    hyperparams = {**FAST_HYPERPARAMS["ppo"], "normalize": True}
    train_fast(fast_settings("ppo", ENV, run, timesteps=64, hyperparams=hyperparams))
    return run


@pytest.fixture(scope="module")
def zoo_run(tmp_path_factory, trained_run):
    """rl-zoo3's layout (logs/ppo/mobman-Reach3R-v0_1), its YAML written as rl-zoo3 writes it (OrderedDict)."""
    from collections import OrderedDict

    import yaml

    from mobman.training.runs import VECNORMALIZE_FILE

    run = tmp_path_factory.mktemp("logs") / "ppo" / "mobman-Reach3R-v0_1"
    params = run / "mobman-Reach3R-v0"
    params.mkdir(parents=True)
    shutil.copy(trained_run / FINAL / MODEL_FILE, run / "mobman-Reach3R-v0.zip")
    shutil.copy(trained_run / FINAL / VECNORMALIZE_FILE, params / VECNORMALIZE_FILE)
    config = OrderedDict([("n_timesteps", 64), ("normalize", True), ("policy", "MlpPolicy")])
    args = OrderedDict([("algo", "ppo"), ("env", ENV), ("env_kwargs", {"backend": "kinematic"})])
    (params / "config.yml").write_text(yaml.dump(config))
    (params / "args.yml").write_text(yaml.dump(args))
    assert "python/object/apply:collections.OrderedDict" in (params / "args.yml").read_text()
    return run


def _recorded_policies(out):
    return json.loads((out / "run.json").read_text())["policies"]


def test_run_json_stores_the_spaces_in_plain_json(trained_run):
    info = json.loads((trained_run / RUN_FILE).read_text())
    (observation,), (action,) = _spaces()
    assert info["observation_space"] == {"type": "Box", "shape": [observation]}
    assert info["action_space"] == {"type": "Box", "shape": [action]}


def test_another_robot_is_refused_naming_both_shapes_before_loading(capsys, tmp_path, trained_run, monkeypatch):
    from stable_baselines3 import PPO

    def no_unpickling(*args, **kwargs):
        raise AssertionError("the model was loaded before the spaces were checked")

    monkeypatch.setattr(PPO, "load", no_unpickling)
    status = main(
        ["--policy", str(trained_run), *KINEMATIC, "robot=dual_arm", "--out", str(tmp_path / "out"), *FAST_EVAL]
    )
    err = capsys.readouterr().err
    (ours,), _ = _spaces()
    (theirs,), _ = _spaces(robot="dual_arm")
    assert status == 2 and "Traceback" not in err
    assert f"Box({ours},)" in err and f"Box({theirs},)" in err and str(trained_run) in err


def test_a_run_without_stored_spaces_is_checked_after_loading(run_dir):
    import gymnasium as gym

    from mobman.training.runs import load_policy

    env = gym.make(ENV, backend="kinematic", robot="dual_arm")
    with pytest.raises(ValueError, match=r"trained with observations Box\(\d+,\), but .* has Box\(\d+,\)"):
        load_policy(run_dir, ENV, env=env)
    env.close()


def test_a_damaged_pickle_is_refused_by_the_manifest_before_it_is_unpickled(tmp_path, trained_run):
    from mobman.training.runs import VECNORMALIZE_FILE, load_policy

    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    # Unpickling this would import a module that does not exist.
    (run / FINAL / VECNORMALIZE_FILE).write_bytes(b"cno_such_module_for_this_test\nthing\n.")
    with pytest.raises(ValueError, match=r"final/ is incomplete or damaged: vecnormalize.pkl has \d+ bytes"):
        load_policy(run, ENV)


def test_a_run_json_of_an_unknown_format_version_is_refused(tmp_path, trained_run):
    from mobman.training.runs import load_policy

    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    info = json.loads((run / RUN_FILE).read_text())
    (run / RUN_FILE).write_text(json.dumps({**info, "format_version": 99}))
    with pytest.raises(ValueError, match="format version 99"):
        load_policy(run, ENV)


def test_a_bare_sb3_zip_is_scored_and_recorded_as_such(capsys, tmp_path, trained_run):
    model = tmp_path / "agent.zip"
    shutil.copy(trained_run / FINAL / MODEL_FILE, model)
    out = tmp_path / "out"
    status = main(["--policy", str(model), *KINEMATIC, "--out", str(out), *FAST_EVAL])
    assert status == 0, capsys.readouterr().err
    from mobman.training.runs import saved_model_fingerprint

    assert _recorded_policies(out)["sb3-zip:agent"] == {
        "label": "sb3-zip:agent", "kind": "sb3-zip", "source": str(model.resolve()), "params": {},
        "fingerprint": saved_model_fingerprint("sb3-zip", model),
    }  # fmt: skip


def test_an_rl_zoo3_run_is_scored_with_its_normalisation(capsys, tmp_path, zoo_run):
    import gymnasium as gym

    from mobman.training.runs import load_zoo_policy

    env = gym.make(ENV, backend="kinematic", max_episode_steps=50)
    policy = load_zoo_policy(zoo_run, ENV, env=env)
    assert policy.algo == "ppo" and policy.obs_normalizer is not None
    assert policy.env_kwargs == {"backend": "kinematic"}
    obs, _ = env.reset(seed=1)
    action, _ = policy.predict(obs)
    expected, _ = policy.model.predict(policy.obs_normalizer.normalize_obs(obs), deterministic=True)
    np.testing.assert_allclose(action, expected)
    env.close()

    out = tmp_path / "out"
    status = main(["--policy", str(zoo_run), *KINEMATIC, "--out", str(out), *FAST_EVAL])
    assert status == 0, capsys.readouterr().err
    record = _recorded_policies(out)["rl-zoo3:mobman-Reach3R-v0_1"]
    assert record["kind"] == "rl-zoo3" and record["source"] == str(zoo_run.resolve())


def test_an_rl_zoo3_run_of_another_env_is_refused(zoo_run):
    from mobman.training.runs import load_zoo_policy

    with pytest.raises(ValueError, match="was trained for 'mobman/Reach3R-v0', not for 'mobman/ReachRPR-v0'"):
        load_zoo_policy(zoo_run, "mobman/ReachRPR-v0")


def test_a_zip_of_other_spaces_is_refused_from_its_json_data(tmp_path, monkeypatch):
    import gymnasium as gym
    from stable_baselines3 import PPO

    from mobman.training.runs import load_zip_policy

    pendulum = gym.make("Pendulum-v1")
    PPO("MlpPolicy", pendulum, n_steps=64, batch_size=64, device="cpu").save(tmp_path / "pendulum.zip")
    pendulum.close()

    def no_unpickling(*args, **kwargs):
        raise AssertionError("the model was loaded before the spaces were checked")

    monkeypatch.setattr(PPO, "load", no_unpickling)
    env = gym.make(ENV, backend="kinematic")
    (observation,), _ = _spaces()
    with pytest.raises(ValueError, match=rf"trained with observations Box\(3,\), but .* has Box\({observation},\)"):
        load_zip_policy(tmp_path / "pendulum.zip", ENV, env=env)
    env.close()


def test_a_zip_whose_schedules_need_an_absent_package_loads_for_prediction(tmp_path, monkeypatch, trained_run):
    """rl-zoo3 pickles its own schedule functions: scoring its zips must not need rl_zoo3 installed."""
    import sys

    import gymnasium as gym
    from stable_baselines3 import PPO

    from mobman.training.runs import load_zip_policy

    (tmp_path / "schedules_only_here.py").write_text("def linear(progress):\n    return 3e-4 * progress\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import schedules_only_here

    env = gym.make(ENV, backend="kinematic")
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, learning_rate=schedules_only_here.linear, device="cpu")
    model.save(tmp_path / "zoo_like.zip")
    monkeypatch.delitem(sys.modules, "schedules_only_here")
    (tmp_path / "schedules_only_here.py").unlink()
    policy = load_zip_policy(tmp_path / "zoo_like.zip", ENV, env=env)
    action, _ = policy.predict(env.reset(seed=0)[0])
    assert env.action_space.shape == action.shape
    env.close()


def test_batch_models_steps_a_saved_run_as_a_batch_close_to_one_at_a_time(capsys, tmp_path, run_dir):
    """--batch-models: the same episodes, one predict call per step for the rows, actions within float32 rounding.

    Sampled actions too: each row draws from its own episode's generator, so a batch's draws are its episodes'.
    """
    from mobman.eval.policies import spec_predicts_batches
    from mobman.eval.results import ResultsFolder

    argv = ["--policy", str(run_dir), "--stochastic", str(run_dir), "--episodes", "6", "--workers", "1"]
    argv += ["--env-kwargs", "backend=kinematic", "max_episode_steps=30", "--no-report", "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "single")]) == 0
    assert main([*argv, "--out", str(tmp_path / "batched"), "--batch-models", "--batch-size", "4"]) == 0
    capsys.readouterr()
    specs = ResultsFolder(tmp_path / "batched").load().policies
    assert specs["sb3:ppo-run0"].params == {"batched": True} and spec_predicts_batches(specs["sb3:ppo-run0"])
    sampled = specs["sb3:ppo-run0:sampled"]
    assert sampled.params == {"sample_actions": True, "batched": True} and spec_predicts_batches(sampled)
    single, batched = (JsonLines(tmp_path / name / "episodes.jsonl").read() for name in ("single", "batched"))
    key = lambda line: (line["policy"], line["episode"])  # noqa: E731
    single, batched = sorted(single, key=key), sorted(batched, key=key)
    assert [key(line) for line in single] == [key(line) for line in batched]
    for one, many in zip(single, batched):
        assert (one["seed"], one["success"], one["steps"]) == (many["seed"], many["success"], many["steps"])
        np.testing.assert_allclose(many["final_error"], one["final_error"], rtol=1e-4)
    errors = {line["episode"]: line["final_error"] for line in single if line["policy"].endswith(":sampled")}
    modes = {line["episode"]: line["final_error"] for line in single if not line["policy"].endswith(":sampled")}
    assert errors != modes  # the sampled episodes are draws, not the mode


def test_sampled_actions_of_a_batch_are_those_of_each_episode_alone_whatever_its_rows(run_dir):
    """Rows keep their episodes' generators through the state they return, when a batch is cut to some rows."""
    from mobman.envs.ids import make_env
    from mobman.training.runs import load_policy

    env = make_env(ENV, {"backend": "kinematic"})
    observations = np.stack([env.reset(seed=seed)[0] for seed in range(5)])
    alone = []
    for row in range(5):
        policy = load_policy(run_dir, ENV, sample_actions=True, env=env)
        first, state = policy.predict(observations[row], episode_start=np.array([True]))
        second, _ = policy.predict(observations[row], state=state, episode_start=np.array([False]))
        alone.append((first, second))
    policy = load_policy(run_dir, ENV, sample_actions=True, env=env)
    policy.take_batches()
    first, state = policy.predict(observations, episode_start=np.ones(5, dtype=bool))
    live = np.array([0, 2, 3])  # rows 1 and 4 have ended: the batch goes on with the others
    second, _ = policy.predict(observations[live], state=state[live], episode_start=np.zeros(3, dtype=bool))
    for row in range(5):
        np.testing.assert_allclose(first[row], alone[row][0], atol=1e-6)
    for index, row in enumerate(live):
        np.testing.assert_allclose(second[index], alone[row][1], atol=1e-6)
    assert not np.allclose(first[live], second)  # a second draw, not the first again
    with pytest.raises(ValueError, match=r"one integer episode id per row, 3 rows; got float64 of shape \(2,\)"):
        policy.predict(observations[live], state=np.zeros(2), episode_start=np.zeros(3, dtype=bool))
    env.close()


@pytest.fixture(scope="module")
def goal_features_run(tmp_path_factory):
    """A normalised PPO run trained with goal_features=True."""
    from tests.training.conftest import FAST_ENV_KWARGS, FAST_HYPERPARAMS
    from tests.training.helpers import fast_settings, train_fast

    run = tmp_path_factory.mktemp("goal-features") / "run"
    hyperparams = {**FAST_HYPERPARAMS["ppo"], "normalize": True}
    env_kwargs = {**FAST_ENV_KWARGS, "goal_features": True}
    train_fast(fast_settings("ppo", ENV, run, timesteps=64, hyperparams=hyperparams, env_kwargs=env_kwargs))
    return run


def test_a_run_trained_with_goal_features_acts_on_an_env_without_them_as_on_one_with_them(goal_features_run):
    from mobman.envs.ids import make_env
    from mobman.training.runs import load_policy

    plain = make_env(ENV, {"backend": "kinematic"})
    featured = make_env(ENV, {"backend": "kinematic", "goal_features": True})
    on_plain = load_policy(goal_features_run, ENV, env=plain)
    on_featured = load_policy(goal_features_run, ENV, env=featured)
    assert on_plain.appends_goal_features == (3, False) and on_featured.appends_goal_features is None
    assert on_plain.observation_space == plain.observation_space
    assert on_featured.observation_space.shape == featured.observation_space.shape
    obs, _ = plain.reset(seed=4)
    reference, _ = featured.reset(seed=4)
    batch = []
    for _ in range(20):
        action, _ = on_plain.predict(obs)
        expected, _ = on_featured.predict(reference)
        np.testing.assert_allclose(action, expected, atol=1e-4)  # the features' float32 rounding
        batch.append(obs)
        obs, *_ = plain.step(action)
        reference, *_ = featured.step(action)
    rows, _ = on_plain.predict(np.array(batch))
    np.testing.assert_allclose(rows, [on_plain.predict(row)[0] for row in batch], atol=1e-6)
    # only the goal features are made up: another robot is still refused, naming both shapes
    with pytest.raises(ValueError, match=r"was trained with observations Box\(22,\), but .* has Box\(24,\)"):
        load_policy(goal_features_run, ENV, env=make_env(ENV, {"backend": "kinematic", "robot": "dual_arm"}))


def test_a_goal_features_run_is_scored_on_the_suite_beside_a_controller(capsys, tmp_path, goal_features_run):
    argv = ["--policy", "pinv", "--policy", str(goal_features_run), *KINEMATIC, *FAST_EVAL[2:], "--episodes", "3"]
    assert main([*argv, "--out", str(tmp_path / "single")]) == 0, capsys.readouterr().err
    assert main([*argv, "--out", str(tmp_path / "batched"), "--batch-models"]) == 0, capsys.readouterr().err
    for name in ("single", "batched"):
        lines = JsonLines(tmp_path / name / "episodes.jsonl").read()
        agent = [line for line in lines if line["policy"].startswith("sb3:")]
        assert [line["seed"] for line in agent] == [line["seed"] for line in lines if line["policy"] == "pinv"]
        assert len(agent) == 3


def test_results_of_a_run_that_has_changed_since_are_not_taken_for_the_new_models(capsys, tmp_path):
    """A run resumed past the model that was scored: the same command into the same folder is refused, naming it."""
    from mobman.envs.ids import make_env
    from mobman.eval.policies import PolicyError, build_policy, parse_policy
    from mobman.training.experiment import Options, open_run
    from tests.training.helpers import fast_settings, train_fast

    run_dir = tmp_path / "ppo"
    train_fast(fast_settings("ppo", ENV, run_dir, timesteps=64))
    argv = ["--policy", str(run_dir), "--episodes", "2", "--workers", "1", "--no-report", "--no-progress"]
    argv += ["--env-kwargs", "backend=kinematic", "max_episode_steps=20", "--out", str(tmp_path / "out")]
    assert main(argv) == 0
    capsys.readouterr()
    log = (tmp_path / "out" / "episodes.jsonl").read_bytes()
    before = parse_policy(str(run_dir))
    assert before.fingerprint is not None and parse_policy(str(run_dir)) == before  # the same model, the same spec
    open_run(run_dir, timesteps=128, options=Options(progress_bar=False, verbose=0, torch_threads=1)).train()
    after = parse_policy(str(run_dir))
    assert after.fingerprint != before.fingerprint
    assert main([*argv, "--episodes", "3"]) == 2
    err = capsys.readouterr().err
    assert f"holds results of 'sb3:ppo' from another model at {run_dir.resolve()}" in err
    assert f"fingerprint {before.fingerprint}, now {after.fingerprint}" in err and "retrained or resumed" in err
    assert (tmp_path / "out" / "episodes.jsonl").read_bytes() == log  # nothing scored, nothing lost
    # a folder written before specs carried the fingerprint takes the model as it is now
    stored = json.loads((tmp_path / "out" / "run.json").read_text())
    del stored["policies"]["sb3:ppo"]["fingerprint"]
    (tmp_path / "out" / "run.json").write_text(json.dumps(stored))
    assert main([*argv, "--episodes", "3"]) == 0
    capsys.readouterr()
    assert _recorded_policies(tmp_path / "out")["sb3:ppo"]["fingerprint"] == after.fingerprint
    # and a worker refuses a model that changed between the spec and its loading
    env = make_env(ENV, {"backend": "kinematic"})
    with pytest.raises(PolicyError, match=f"its model has changed since this evaluation began .*{before.fingerprint}"):
        build_policy(before, env)
    env.close()
