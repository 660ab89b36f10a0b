"""Run one env for a few hundred steps of random actions and print its metrics.

Usage: ``python -m mobman.envs [--env ID] [--steps N] [--seed S] [--backend NAME]``.
"""

from __future__ import annotations

import argparse
import sys
from typing import cast

import gymnasium as gym
import numpy as np

from mobman.envs import MobileManipulatorEnv  # (importing mobman.envs registers the ids)
from mobman.envs.arguments import non_negative_int, positive_int


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mobman.envs", description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="mobman/Reach3R-v0", help="registered env id")
    parser.add_argument("--steps", type=positive_int, default=300, help="number of steps")
    parser.add_argument("--seed", type=non_negative_int, default=0)
    parser.add_argument("--backend", default=None, help="simulator backend (kinematic or pymunk)")
    args = parser.parse_args(argv)
    kwargs = {} if args.backend is None else {"backend": args.backend}
    try:
        env = gym.make(args.env, **kwargs)
    except (gym.error.Error, ValueError) as error:
        parser.error(str(error))
    env.action_space.seed(args.seed)
    _, info = env.reset(seed=args.seed)
    episodes, total_reward, total_cost = 1, 0.0, 0.0
    jpinv, margin, distance = [], [], []
    for _ in range(args.steps):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        total_reward += float(reward)
        total_cost += info["cost"]
        jpinv.append(info["jpinv_norm"])
        margin.append(info["joint_margin"])
        distance.append(info["distance"])
        if terminated or truncated:
            episodes += 1
            env.reset()
    env.close()
    unwrapped = cast(MobileManipulatorEnv, env.unwrapped)
    print(f"env {args.env} (robot {unwrapped.robot.name}, backend {unwrapped.backend}), {args.steps} random steps")
    print(f"  episodes started      {episodes}")
    print(f"  total reward          {total_reward:.3f}")
    print(f"  steps with cost 1     {int(total_cost)} ({total_cost / args.steps:.1%})")
    print(f"  ||J^dagger||          median {np.median(jpinv):.3f}, max {np.max(jpinv):.3f} 1/m")
    print(f"  d(q, F^c)             min {np.min(margin):.3f}, median {np.median(margin):.3f}")
    print(f"  distance to set-point final {distance[-1]:.3f} m, min {np.min(distance):.3f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
