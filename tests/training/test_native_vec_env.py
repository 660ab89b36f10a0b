"""``--vec-env native``: SB3's VecEnv over a Gymnasium vector env gives what DummyVecEnv + Monitor give."""

from __future__ import annotations

import json
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from stable_baselines3 import PPO
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from mobman.training import checkpoint, runs
from mobman.training.environment import default_vec_env, make_native_vec_env, make_vec_env
from mobman.training.experiment import Options, prepare_run
from mobman.training.vector import GymnasiumVecEnv
from tests.training.helpers import fast_settings, run_main, train_fast

#: Short episodes, and a goal tolerance that some rows reach, so rows both terminate and truncate.
SHORT_EPISODES = {"backend": "kinematic", "max_episode_steps": 20, "success_tolerance": 3.0}

N_ENVS = 3
SEED = 7


def _sync_vector_env(env_id, num_envs=N_ENVS, autoreset_mode=AutoresetMode.SAME_STEP, **kwargs):
    vector_kwargs = {"autoreset_mode": autoreset_mode}
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="sync", vector_kwargs=vector_kwargs, **kwargs)


def _dummy_vec_env(env_id, num_envs=N_ENVS, **kwargs):
    def make():
        return Monitor(gym.make(env_id, **kwargs), info_keywords=("is_success",))

    return DummyVecEnv([make for _ in range(num_envs)])


def _assert_same(expected, actual, where="info"):
    """Equal values, arrays equal element by element with the same dtype, ``episode["t"]`` (wall time) aside."""
    if isinstance(expected, dict):
        assert isinstance(actual, dict), where
        assert sorted(expected) == sorted(actual), f"{where}: keys {sorted(expected)} != {sorted(actual)}"
        for key in expected:
            if where.endswith("['episode']") and key == "t":
                continue
            _assert_same(expected[key], actual[key], f"{where}[{key!r}]")
    elif isinstance(expected, (list, tuple)):
        assert type(actual) is type(expected) and len(actual) == len(expected), where
        for index, (value, other) in enumerate(zip(expected, actual, strict=True)):
            _assert_same(value, other, f"{where}[{index}]")
    elif isinstance(expected, np.ndarray):
        assert isinstance(actual, np.ndarray) and actual.dtype == expected.dtype, where
        np.testing.assert_array_equal(actual, expected, err_msg=where)
    else:
        assert actual == expected, f"{where}: {actual!r} != {expected!r}"


def _random_actions(venv, steps, seed=0):
    generator = np.random.default_rng(seed)
    low, high = venv.action_space.low, venv.action_space.high
    return generator.uniform(low, high, (steps, venv.num_envs, *venv.action_space.shape)).astype(np.float32)


@pytest.mark.parametrize("env_id", ["mobman/Reach3R-v0", "mobman/Reach3RGoal-v0"])
def test_steps_and_autoresets_match_dummy_vec_env_with_monitor(env_id):
    expected_env = _dummy_vec_env(env_id, **SHORT_EPISODES)
    actual_env = GymnasiumVecEnv(_sync_vector_env(env_id, **SHORT_EPISODES), info_keywords=("is_success",))
    expected_env.seed(SEED)
    actual_env.seed(SEED)
    _assert_same(expected_env.reset(), actual_env.reset(), "reset obs")
    _assert_same(expected_env.reset_infos, actual_env.reset_infos, "reset_infos")
    endings = {"terminated": 0, "truncated": 0}
    for step, actions in enumerate(_random_actions(expected_env, 45)):
        expected = expected_env.step(actions)
        actual = actual_env.step(actions)
        for name, value, other in zip(("obs", "rewards", "dones"), expected[:3], actual[:3], strict=True):
            _assert_same(value, other, f"step {step} {name}")
        assert actual[1].dtype == np.float32 and actual[2].dtype == bool
        for row, (info, other) in enumerate(zip(expected[3], actual[3], strict=True)):
            _assert_same(info, other, f"step {step} row {row} info")
            if expected[2][row]:
                assert "terminal_observation" in other and "is_success" in other["episode"]
                endings["truncated" if other["TimeLimit.truncated"] else "terminated"] += 1
        _assert_same(expected_env.reset_infos, actual_env.reset_infos, f"step {step} reset_infos")
    assert endings["terminated"] > 0 and endings["truncated"] > 0, endings
    expected_env.close()
    actual_env.close()


def test_seed_is_used_by_one_reset_only():
    venv = GymnasiumVecEnv(_sync_vector_env("mobman/Reach3R-v0", **SHORT_EPISODES))
    venv.seed(SEED)
    first = venv.reset()
    again = venv.reset()
    venv.seed(SEED)
    np.testing.assert_array_equal(venv.reset(), first)
    assert not np.array_equal(again, first)
    assert not np.array_equal(first[0], first[1])  # row i is seeded with SEED + i
    venv.close()


def test_attributes_reach_each_row_env():
    venv = GymnasiumVecEnv(_sync_vector_env("mobman/Reach3R-v0", num_envs=2, **SHORT_EPISODES))
    generators = venv.get_attr("np_random")
    assert len(generators) == 2 and generators[0] is not generators[1]
    venv.set_attr("np_random", np.random.default_rng(1), indices=[1])
    assert venv.get_attr("np_random", indices=1)[0].bit_generator.state == np.random.default_rng(1).bit_generator.state
    assert venv.env_method("get_wrapper_attr", "spec", indices=[0])[0].id == "mobman/Reach3R-v0"
    assert venv.env_is_wrapped(Monitor) == [True, True]
    assert venv.env_is_wrapped(gym.wrappers.TimeLimit) == [True, True]
    assert venv.env_is_wrapped(gym.wrappers.NormalizeObservation, indices=[0]) == [False]
    venv.close()


class OneObjectVectorEnv(gym.vector.VectorEnv):
    """A vector env holding its rows out of reach (no ``envs``), as a native one does; it steps a sync one."""

    def __init__(self, num_envs=2, **kwargs):
        self._rows = _sync_vector_env("mobman/Reach3R-v0", num_envs=num_envs, **kwargs)
        self.num_envs = num_envs
        self.metadata = self._rows.metadata
        self.single_observation_space = self._rows.single_observation_space
        self.single_action_space = self._rows.single_action_space
        self.observation_space = self._rows.observation_space
        self.action_space = self._rows.action_space
        self.resets = 0

    def reset(self, *, seed=None, options=None):
        self.resets += 1
        return self._rows.reset(seed=seed, options=options)

    def step(self, actions):
        return self._rows.step(actions)

    def close_extras(self, **kwargs):
        self._rows.close()


class RowAttributesVectorEnv(OneObjectVectorEnv):
    """The same, with Gymnasium's per-row ``get_attr`` and ``set_attr``."""

    def get_attr(self, name):
        return self._rows.get_attr(name)

    def set_attr(self, name, values):
        self._rows.set_attr(name, values)


def test_a_vector_env_without_row_envs_is_addressed_as_one_object():
    venv = GymnasiumVecEnv(OneObjectVectorEnv(num_envs=2, **SHORT_EPISODES))
    generators = venv.get_attr("np_random")
    assert len(generators) == 2 and generators[0] is generators[1]
    replacement = np.random.default_rng(3)
    venv.set_attr("np_random", replacement, indices=[1])
    assert venv.env.np_random is replacement
    assert venv.env_method("reset", indices=[0, 1])[0][0].shape == (2, 17) and venv.env.resets == 1
    assert venv.env_is_wrapped(Monitor) == [True, True]
    assert venv.env_is_wrapped(gym.wrappers.TimeLimit, indices=[0]) == [False]
    states = checkpoint.rng_states(venv)
    checkpoint.restore_rng_states(states, venv)
    venv.close()


#: Vector envs whose rows' generators a checkpoint holds one by one.
ROW_GENERATOR_ENVS = {
    "sync": lambda: _sync_vector_env("mobman/Reach3R-v0", num_envs=2, **SHORT_EPISODES),
    "per-row get_attr and set_attr": lambda: RowAttributesVectorEnv(num_envs=2, **SHORT_EPISODES),
}


@pytest.mark.parametrize("kind", ROW_GENERATOR_ENVS)
def test_checkpointed_row_generators_are_restored_into_a_new_vec_env(kind):
    def make(seed):
        venv = GymnasiumVecEnv(ROW_GENERATOR_ENVS[kind]())
        venv.seed(seed)
        return venv

    venv = make(SEED)
    venv.reset()
    venv.step(_random_actions(venv, 1)[0])
    states = pickle.loads(pickle.dumps(checkpoint.rng_states(venv)))  # as a checkpoint stores them
    restored = make(0)
    checkpoint.restore_rng_states(states, restored)
    assert [g.bit_generator.state for g in restored.get_attr("np_random")] == [
        g.bit_generator.state for g in states["envs"]
    ]
    np.testing.assert_array_equal(restored.reset(), venv.reset())  # the seed of make_vec_env is not replayed
    venv.close()
    restored.close()


@pytest.mark.parametrize("vector", ["sync", "registered"])
def test_ppo_learns_the_same_parameters_as_on_dummy_vec_env(vector):
    """``registered``: what ``--vec-env native`` builds (the id's vector_entry_point once it has one)."""

    def learn(vec_env):
        if vec_env == "sync":
            venv = GymnasiumVecEnv(_sync_vector_env("mobman/Reach3R-v0", 2, **SHORT_EPISODES), ("is_success",))
            venv.seed(SEED)
        else:
            venv = make_vec_env("mobman/Reach3R-v0", 2, SHORT_EPISODES, seed=SEED, vec_env=vec_env)
        venv = VecNormalize(venv)
        policy_kwargs = {"net_arch": [16, 16]}
        model = PPO("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=2, policy_kwargs=policy_kwargs, seed=SEED)
        model.learn(320)
        venv.close()
        return model.policy.state_dict(), venv.obs_rms.mean, model.ep_info_buffer

    expected_parameters, expected_mean, expected_episodes = learn("dummy")
    parameters, mean, episodes = learn("sync" if vector == "sync" else "native")
    for name, tensor in expected_parameters.items():
        assert parameters[name].equal(tensor), name
    np.testing.assert_array_equal(mean, expected_mean)
    assert len(expected_episodes) > 0
    assert [(e["r"], e["l"], e["is_success"]) for e in episodes] == [
        (e["r"], e["l"], e["is_success"]) for e in expected_episodes
    ]


CLI_RUN = [
    "--algo", "ppo", "--env", "mobman/Reach3R-v0", "--env-kwargs", "backend=kinematic", "max_episode_steps=50",
    "--timesteps", "128", "--n-envs", "2", "--vec-env", "native", "--save-freq", "64", "--eval-freq", "64",
    "--eval-episodes", "1", "--no-progress-bar", "-v", "0",
    "--hyperparams", "n_steps=32", "batch_size=32", "n_epochs=1", "policy_kwargs=dict(net_arch=[16, 16])",
]  # fmt: skip


def test_cli_run_on_native_vec_env_writes_checkpoints_and_resumes(capsys, tmp_path):
    run_dir = tmp_path / "run"
    status, err = run_main(capsys, [*CLI_RUN, "--out", str(run_dir)])
    assert status == 0, err
    info = runs.read_run_info(run_dir)
    assert info["vec_env"] == "native" and info["num_timesteps"] == 128
    latest = json.loads((run_dir / runs.CHECKPOINTS / runs.LATEST).read_text())
    assert latest["num_timesteps"] == 128
    folder = runs.find_checkpoint(run_dir).folder
    assert (folder / runs.VECNORMALIZE_FILE).is_file()
    assert len(checkpoint.load_rng_states(folder)["envs"]) == 2  # one generator per row
    status, err = run_main(capsys, ["--resume", str(run_dir), "--timesteps", "256", "--no-progress-bar", "-v", "0"])
    assert status == 0, err
    info = runs.read_run_info(run_dir)
    assert info["vec_env"] == "native" and info["num_timesteps"] == 256 and info["status"] == "finished"


def test_run_settings_default_to_native_only_for_ids_with_a_vector_entry_point(tmp_path):
    env_id = "mobman/Reach3R-v0"
    settings = fast_settings("ppo", env_id, tmp_path / "run", vec_env=None)
    experiment = prepare_run(settings, Options(progress_bar=False, verbose=0, command="test"))
    experiment.close()
    has_vector_entry_point = gym.spec(env_id).vector_entry_point is not None
    assert runs.read_run_info(tmp_path / "run")["vec_env"] == ("native" if has_vector_entry_point else "dummy")


@pytest.fixture
def vector_id():
    """An id whose ``vector_entry_point`` builds a SAME_STEP vector env (and records that it was called)."""
    calls = []

    def vector_entry_point(num_envs, autoreset_mode, **kwargs):
        calls.append(autoreset_mode)
        return _sync_vector_env("mobman/Reach3R-v0", num_envs=num_envs, autoreset_mode=autoreset_mode, **kwargs)

    env_id = "mobman-test/VectorReach3R-v0"
    gym.register(
        env_id,
        entry_point=gym.spec("mobman/Reach3R-v0").entry_point,
        vector_entry_point=vector_entry_point,
        max_episode_steps=20,
        kwargs={"robot": "paper_3r"},
    )
    yield env_id, calls
    del gym.registry[env_id]


def test_an_id_with_a_vector_entry_point_is_built_from_it_and_is_the_default(vector_id):
    env_id, calls = vector_id
    assert default_vec_env(env_id) == "native"
    venv = make_native_vec_env(env_id, 2, {"backend": "kinematic"})
    assert calls == [AutoresetMode.SAME_STEP] and venv.num_envs == 2
    venv.seed(SEED)
    assert venv.reset().shape == (2, *venv.observation_space.shape)
    venv.close()


def test_vector_env_of_another_autoreset_mode_is_refused():
    vector = _sync_vector_env("mobman/Reach3R-v0", autoreset_mode=AutoresetMode.NEXT_STEP, **SHORT_EPISODES)
    with pytest.raises(ValueError, match="NEXT_STEP"):
        GymnasiumVecEnv(vector)
    vector.close()


def test_a_single_env_is_refused():
    with pytest.raises(TypeError, match="gymnasium.vector.VectorEnv"):
        GymnasiumVecEnv(gym.make("mobman/Reach3R-v0", backend="kinematic"))


def test_action_batch_of_the_wrong_shape_is_refused():
    venv = GymnasiumVecEnv(_sync_vector_env("mobman/Reach3R-v0", num_envs=2, **SHORT_EPISODES))
    venv.reset()
    wrong = np.zeros((3, *venv.action_space.shape), dtype=np.float32)
    with pytest.raises(ValueError, match=r"actions of shape \(3, 5\), expected \(2, 5\)"):
        venv.step(wrong)
    venv.close()


def test_unknown_vec_env_is_refused(capsys, tmp_path):
    with pytest.raises(ValueError, match="'threads'"):
        train_fast(fast_settings("ppo", "mobman/Reach3R-v0", tmp_path / "run", vec_env="threads"))
    status, err = run_main(capsys, [*CLI_RUN, "--vec-env", "threads", "--out", str(tmp_path / "cli")])
    assert status == 2 and "invalid choice: 'threads'" in err
