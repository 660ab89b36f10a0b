"""Closed-loop rollouts of a controller on the kinematic backend, recorded step by step."""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

import mobman.controllers as controllers
import mobman.envs  # noqa: F401


@dataclass
class Rollout:
    """Per-step records; index k is the state before action k (``states`` has one more entry)."""

    modes: list = field(default_factory=list)
    descriptions: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    ee: list = field(default_factory=list)
    q: list = field(default_factory=list)
    pose: list = field(default_factory=list)
    jpinv: list = field(default_factory=list)
    margin: list = field(default_factory=list)
    success: bool = False
    steps: int = 0

    def array(self, name):
        return np.array(getattr(self, name))


def run(policy, env, seed=None, options=None, max_steps=1200) -> Rollout:
    observation, info = env.reset(seed=seed, options=options)
    record = Rollout()
    state, start = None, np.array([True])

    def keep(info):
        record.ee.append(info["ee_pos"])
        record.q.append(info["q"])
        record.pose.append(info["base_pose"])
        record.jpinv.append(info["jpinv_norm"])
        record.margin.append(info["joint_margin"])

    keep(info)
    for _ in range(max_steps):
        action, state = policy.predict(observation, state, start)
        start = np.array([False])
        description = policy.describe(state)[0]
        record.descriptions.append(description)
        record.modes.append(description["mode"])
        record.actions.append(np.asarray(action, dtype=float))
        observation, _, terminated, truncated, info = env.step(action)
        keep(info)
        record.steps += 1
        if terminated or truncated:
            break
    record.success = bool(info["is_success"])
    return record


def make_env(env_id="mobman/Reach3R-v0", **kwargs):
    kwargs.setdefault("backend", "kinematic")
    return gym.make(env_id, max_episode_steps=1200, **kwargs)


def make_policy(name, env, **params):
    return controllers.make(name, env, **params)


def visits(record: Rollout):
    """Run-length encoding of the modes: ``[(mode, transition, first step, length), ...]``.

    Two transitions in a row (``e -> t -> m -> t -> p`` with no step in m) are two visits.
    """
    runs = []
    for k, description in enumerate(record.descriptions):
        key = (description["mode"], description["transition"])
        if runs and tuple(runs[-1][:2]) == key:
            runs[-1][3] += 1
        else:
            runs.append([key[0], key[1], k, 1])
    return [tuple(r) for r in runs]
