"""The Lagrangian penalty budgets ``info["cost"]`` from one number, or each named cost with its own multiplier."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from mobman.eval.storage import read_json, write_json
from mobman.training import runs
from mobman.training.experiment import LagrangianSettings, Options, open_run
from mobman.training.lagrangian import LagrangianPenalty, budgets_of, find_lagrangian, parse_budget
from tests.training.conftest import FAST_ENV_KWARGS
from tests.training.helpers import fast_settings, train_fast

#: Costs of :class:`CostEnv` on every step: a singular arm always, a joint near its limit never.
COSTS = {"cost": 1.0, "cost_singularity": 1.0, "cost_joint_limit": 0.0}


class CostEnv(gym.Env):
    """Episodes of 4 steps with reward 1 and the fixed costs of :data:`COSTS` (or the keys given)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, costs: dict[str, float] = COSTS) -> None:
        self.costs, self.steps = dict(costs), 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.steps = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.steps += 1
        return np.zeros(1, np.float32), 1.0, self.steps >= 4, False, dict(self.costs)


def penalty(budget, costs=COSTS, **options) -> LagrangianPenalty:
    wrapper = LagrangianPenalty(DummyVecEnv([lambda: CostEnv(costs)] * 2), budget, **options)
    wrapper.reset()
    return wrapper


def steps(wrapper: LagrangianPenalty, count: int) -> np.ndarray:
    rewards = []
    for _ in range(count):
        _, reward, _, _ = wrapper.step(np.zeros((wrapper.num_envs, 1), np.float32))
        rewards.append(reward)
    return np.array(rewards)


def test_a_number_budgets_info_cost_with_one_multiplier_as_before():
    wrapper = penalty(0.25, multiplier_lr=0.5, update_interval=8)
    assert wrapper.budgets == {"cost": 0.25}
    np.testing.assert_allclose(steps(wrapper, 4), 1.0)  # lambda 0 until the first update
    assert wrapper.multiplier == pytest.approx(0.5 * (1.0 - 0.25))
    assert wrapper.log_values() == {"multiplier": wrapper.multiplier, "episode_cost_rate": 1.0}
    np.testing.assert_allclose(steps(wrapper, 1), 1.0 - wrapper.multiplier)


def test_per_key_budgets_keep_one_multiplier_each_and_penalise_their_sum():
    budget = {"cost_singularity": 0.0, "cost_joint_limit": 0.5}
    wrapper = penalty(budget, multiplier_lr=0.5, initial_multiplier=0.1, update_interval=8)
    steps(wrapper, 4)
    # singularity cost 1 above its budget 0 pushes its multiplier up; joint-limit cost 0 below 0.5 pulls it to 0
    assert wrapper.multipliers == pytest.approx({"cost_singularity": 0.1 + 0.5, "cost_joint_limit": 0.0})
    assert wrapper.last_episode_costs == {"cost_singularity": 1.0, "cost_joint_limit": 0.0}
    assert wrapper.log_values() == {
        "multiplier/cost_singularity": pytest.approx(0.6),
        "episode_cost_rate/cost_singularity": 1.0,
        "multiplier/cost_joint_limit": 0.0,
        "episode_cost_rate/cost_joint_limit": 0.0,
    }
    assert wrapper.multiplier == pytest.approx(0.6)  # one-number summary for existing consumers: the largest
    np.testing.assert_allclose(steps(wrapper, 1), 1.0 - 0.6 * 1.0 - 0.0 * 0.0)


def test_a_budgeted_key_missing_from_info_is_refused_and_nothing_is_counted():
    wrapper = penalty({"cost_singularty": 0.01}, update_interval=2)
    with pytest.raises(ValueError, match=r"info\['cost_singularty'\], which this step's info lacks"):
        steps(wrapper, 1)
    assert wrapper.state_dict()["steps_since_update"] == 0 and not wrapper._episode_length.any()


def test_multipliers_per_key_survive_a_state_round_trip():
    budget = {"cost_singularity": 0.0, "cost_joint_limit": 0.5}
    options = {"multiplier_lr": 0.5, "initial_multiplier": 0.3, "update_interval": 24}
    wrapper = penalty(budget, **options)
    steps(wrapper, 8)  # two whole episodes per env, finished but not yet used for an update
    state = json.loads(json.dumps(wrapper.state_dict()))  # as state.json stores it
    assert len(state["finished"]["cost_singularity"]) == 4 and state["steps_since_update"] == 16
    restored = penalty(budget, **options)
    restored.load_state_dict(state)
    assert json.dumps(restored.state_dict()) == json.dumps(wrapper.state_dict())  # NaN compares as text
    np.testing.assert_allclose(steps(restored, 4), steps(wrapper, 4))
    assert restored.multipliers == wrapper.multipliers
    assert wrapper.multipliers == pytest.approx({"cost_singularity": 0.3 + 0.5, "cost_joint_limit": 0.3 - 0.25})


def test_a_state_saved_before_any_episode_finished_is_read_back_from_the_checkpoint_json(tmp_path):
    # no episode has ended, so the last episode costs are NaN: the checkpoint's strict JSON stores them as null
    wrapper = penalty({"cost_singularity": 0.0, "cost_joint_limit": 0.5}, update_interval=24)
    steps(wrapper, 2)
    assert all(math.isnan(cost) for cost in wrapper.last_episode_costs.values())
    write_json(tmp_path / "state.json", wrapper.state_dict())
    restored = penalty({"cost_singularity": 0.0, "cost_joint_limit": 0.5}, update_interval=24)
    restored.load_state_dict(read_json(tmp_path / "state.json"))
    assert json.dumps(restored.state_dict()) == json.dumps(wrapper.state_dict())
    np.testing.assert_allclose(steps(restored, 4), steps(wrapper, 4))
    assert restored.multipliers == wrapper.multipliers


def test_a_one_multiplier_checkpoint_still_loads_and_mismatched_keys_are_refused():
    old = {"multiplier": 2.5, "last_episode_cost": 0.3, "finished": [0.2, 0.4], "steps_since_update": 6}
    wrapper = penalty(0.05)
    wrapper.load_state_dict(old)
    assert (wrapper.multiplier, wrapper.last_episode_cost) == (2.5, 0.3)
    assert wrapper.state_dict()["finished"] == {"cost": [0.2, 0.4]}
    per_key = penalty({"cost_singularity": 0.01})
    before = per_key.state_dict()
    with pytest.raises(ValueError, match=r"multipliers for \['cost'\], but this run budgets \['cost_singularity'\]"):
        per_key.load_state_dict(old)
    assert per_key.state_dict() == before


def test_budget_text_forms_and_their_errors():
    assert parse_budget("0.05") == 0.05
    assert parse_budget("cost_singularity=0.01,cost_joint_limit=0.0") == {
        "cost_singularity": 0.01,
        "cost_joint_limit": 0.0,
    }
    assert budgets_of("cost_singularity=0.01") == {"cost_singularity": 0.01}
    for text, message in [
        ("1.5", r"budget must be a number in \[0.0, 1.0\], got 1.5"),
        ("cost_singularity=2", r"budget of 'cost_singularity' must be a number in \[0.0, 1.0\], got 2"),
        ("cost_singularity=0.1,cost_singularity=0.2", "'cost_singularity' is given more than once"),
        ("cost_singularity", "or key=budget"),
        ("0.1,cost_joint_limit=0", "expected key=value"),
    ]:
        with pytest.raises(ValueError, match=message):
            parse_budget(text)
    with pytest.raises(ValueError, match="empty mapping"):
        budgets_of({})
    with pytest.raises(ValueError, match=r"budget of 'cost' must be a number in \[0.0, 1.0\], got nan"):
        budgets_of({"cost": math.nan})


def test_per_key_budgets_flow_through_a_run_and_resume_from_its_checkpoint(tmp_path):
    probe = gym.make("mobman/Reach3R-v0", backend="kinematic")
    probe.reset(seed=0)
    _, _, _, _, info = probe.step(probe.action_space.sample())
    if "cost_singularity" not in info:
        pytest.skip("the env does not report per-constraint costs yet")
    run_dir = tmp_path / "run"
    budget = {"cost_singularity": 0.01, "cost_joint_limit": 0.0}
    # epsilon = 10 puts every step inside the joint-margin band: cost_joint_limit 1 on each step
    settings = fast_settings(
        "ppo",
        "mobman/Reach3R-v0",
        run_dir,
        timesteps=128,
        env_kwargs={**FAST_ENV_KWARGS, "epsilon": 10.0},
        lagrangian=LagrangianSettings(budget=budget, multiplier_lr=0.5, update_interval=64),
    )
    train_fast(settings)
    info = runs.read_run_info(run_dir)
    assert info["lagrangian"]["budget"] == budget
    saved = runs.read_json(runs.latest_checkpoint(run_dir) / runs.STATE_FILE)["lagrangian"]
    assert set(saved["multipliers"]) == set(budget) and saved["multipliers"]["cost_joint_limit"] > 0.4
    experiment = open_run(run_dir, 192, Options(progress_bar=False, verbose=0, torch_threads=1, command="test"))
    restored = []
    original = LagrangianPenalty.load_state_dict

    def spy(self, state):
        original(self, state)
        restored.append(dict(self.multipliers))

    LagrangianPenalty.load_state_dict = spy
    try:
        model = experiment.train(resume=True)
    finally:
        LagrangianPenalty.load_state_dict = original
    assert restored == [saved["multipliers"]]
    assert find_lagrangian(model.get_env()).multipliers["cost_joint_limit"] >= saved["multipliers"]["cost_joint_limit"]


class RecordingModel:
    """What ``ConstraintStatsCallback`` reads of a model: its env, its logger and its step count."""

    num_timesteps = 0

    def __init__(self, env) -> None:
        self.env, self.records = env, {}
        self.logger = self

    def get_env(self):
        return self.env

    def record(self, key, value, exclude=None):
        self.records[key] = value


def test_training_logs_each_multiplier_under_its_key():
    from mobman.training.callbacks import ConstraintStatsCallback

    wrapper = penalty({"cost_singularity": 0.0, "cost_joint_limit": 0.5}, multiplier_lr=0.5, update_interval=8)
    steps(wrapper, 4)
    model = RecordingModel(wrapper)
    callback = ConstraintStatsCallback()
    callback.init_callback(model)
    callback.on_training_start({}, {})
    callback.update_locals({"infos": [{}, {}], "dones": np.zeros(2, dtype=bool)})
    callback.on_step()
    logged = {key.removeprefix("lagrangian/"): value for key, value in model.records.items() if "lagrangian" in key}
    assert logged == wrapper.log_values()
