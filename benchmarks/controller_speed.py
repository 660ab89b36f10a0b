"""Cost per action of every controller, beside numpy references measured in the same run.

Observations are recorded once from closed-loop hybrid episodes on the
kinematic backend (so every mode is visited), then each controller's
``predict`` is timed on the same list, with its state carried as in a rollout.
Peers, timed on the Jacobians of the same states: ``np.linalg.pinv`` plus its
2-norm (what a naive resolved-rate step pays per action) and
``np.linalg.svd(..., compute_uv=False)``; and the shared closed-form
``||J^dagger||``.

Usage: ``python benchmarks/controller_speed.py [--env ID] [--steps N] [--repeats R]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any, cast

import gymnasium as gym
import numpy as np

import mobman.controllers as controllers
import mobman.envs  # noqa: F401
from mobman.envs import observation as layout
from mobman.envs.arguments import positive_int
from mobman.envs.mobile_manipulator import MobileManipulatorEnv


def record_observations(env_id: str, steps: int, seed: int = 0) -> list:
    env = gym.make(env_id, backend="kinematic", init_margin=0.1)
    policy = controllers.make("hybrid", env)
    observations: list[tuple[Any, np.ndarray]] = []
    observation, _ = env.reset(seed=seed)
    state, start = None, np.array([True])
    episode = seed
    while len(observations) < steps:
        observations.append((observation, start))
        action, state = policy.predict(observation, state, start)
        start = np.array([False])
        observation, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            episode += 1
            observation, _ = env.reset(seed=episode)
            start = np.array([True])
    return observations


def time_policy(policy, observations, repeats: int) -> float:
    """Best-of-``repeats`` microseconds per ``predict`` call."""
    best = float("inf")
    for _ in range(repeats):
        state = None
        began = time.perf_counter()
        for observation, start in observations:
            _, state = policy.predict(observation, state, start)
        best = min(best, (time.perf_counter() - began) / len(observations))
    return 1e6 * best


def time_call(function, items, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        began = time.perf_counter()
        for item in items:
            function(item)
        best = min(best, (time.perf_counter() - began) / len(items))
    return 1e6 * best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python benchmarks/controller_speed.py", description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="mobman/Reach3R-v0")
    parser.add_argument("--steps", type=positive_int, default=5000, help="recorded observations")
    parser.add_argument("--repeats", type=positive_int, default=5, help="timing repeats, best kept")
    args = parser.parse_args(argv)
    if args.env not in gym.registry:
        parser.error(f"unknown env id {args.env!r}")
    observations = record_observations(args.env, args.steps)
    env = gym.make(args.env, backend="kinematic")
    robot = cast(MobileManipulatorEnv, env.unwrapped).robot
    jacobians = []
    for observation, _ in observations:
        decoded = layout.decode(observation, robot.n)
        jacobians.append(robot.kinematics.jacobian(decoded.q, decoded.base_pose[2]))
    pinv = time_call(lambda J: np.linalg.norm(np.linalg.pinv(J), 2), jacobians, args.repeats)
    svd = time_call(lambda J: np.linalg.svd(J, compute_uv=False), jacobians, args.repeats)
    closed = time_call(lambda q: robot.kinematics.jpinv_norm(q), [layout.decode(o, robot.n).q for o, _ in observations],
                       args.repeats)  # fmt: skip
    print(f"{args.env}: {len(observations)} recorded observations, best of {args.repeats}")
    print("| what | us per call | x np.linalg.pinv + norm |")
    print("| --- | --- | --- |")
    print(f"| np.linalg.pinv(J) + 2-norm (peer) | {pinv:.1f} | 1.00 |")
    print(f"| np.linalg.svd(J, compute_uv=False) (peer) | {svd:.1f} | {svd / pinv:.2f} |")
    print(f"| closed-form ||J^dagger|| (mobman.envs.kinematics) | {closed:.1f} | {closed / pinv:.2f} |")
    for name in controllers.CONTROLLERS:
        cost = time_policy(controllers.make(name, env), observations, args.repeats)
        print(f"| {name}.predict (whole action) | {cost:.1f} | {cost / pinv:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
