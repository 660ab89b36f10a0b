"""Convergence study of the hybrid controller on the exact kinematic backend.

Runs a controller from many random initial conditions per preset and prints,
per env id and controller: the share of starts that reach the set-point within
the time limit (with a 95 % Wilson interval), the constraint violations
(steps with ``d(q, F^c) < eps^e``; steps under task-space control with
``||J^dagger|| > rho``), the failures by kind (the last 10 s alternate
between m and p without returning to e; the last 10 s are all p; other), the
largest end-effector drift within one m- and one p-interval
(:func:`hold_drifts`; equations 15 and 19 ask for none), and the time to goal.

Initial conditions are the env's own sampling (platform pose, ``q`` anywhere
in ``{q in F : d(q, F^c) >= eps^e}`` -- near-singular configurations
included -- and the set-point in the env's annulus) from seeds
``seed .. seed + starts - 1``, so every controller sees the same starts.

On ``--backend pymunk`` the physics tracks the commands only approximately,
so the margin columns report what the physical plant reaches.

Usage::

    python -m mobman.controllers.convergence --starts 1000
    python -m mobman.controllers.convergence --starts 1000 --backend pymunk --controller hybrid
    python -m mobman.controllers.convergence --env mobman/Reach3R-v0 --controller hybrid-paper --starts 200
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from typing import Any, cast

import gymnasium as gym
import numpy as np

import mobman.controllers as controllers
import mobman.envs  # noqa: F401
from mobman.envs.arguments import non_negative_int, positive_int
from mobman.envs.kinematics import joint_parents
from mobman.envs.mobile_manipulator import MobileManipulatorEnv
from mobman.envs.robot import Joint, RobotDescription

DEFAULT_ENVS = ("mobman/Reach3R-v0", "mobman/ReachRPR-v0", "mobman/ReachDualArm-v0")


def random_robot(rng: np.random.Generator, max_joints: int = 5) -> RobotDescription:
    """A random robot that passes :class:`RobotDescription` validation (the family of ``tests/envs/strategies.py``).

    2 to ``max_joints`` joints: a free revolute first joint, then revolute
    joints with symmetric limits in ``[0.5, pi]`` or prismatic joints on
    ``[0, 0.2 .. 1]``, lengths in ``[0.1, 1.5]`` m, some mounted at an offset
    on an earlier link (a tree whose leaves share the operational point),
    an axle offset in ``[-0.3, 0.3]`` m and ``q*`` drawn from the middle half
    of the joint box (redrawn while it is singular).
    """
    n = int(rng.integers(2, max_joints + 1))
    joints = [Joint("revolute", float(rng.uniform(0.1, 1.5)))]
    for i in range(1, n):
        parent = mount = None
        if i >= 2 and rng.random() < 0.5:
            parent = int(rng.integers(0, i))
            mount = (float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.5, 0.5)))
        length = float(rng.uniform(0.1, 1.5))
        if rng.random() < 0.5:
            limit = float(rng.uniform(0.5, math.pi))
            joints.append(Joint("revolute", length, lower=-limit, upper=limit, parent=parent, mount=mount))
        else:
            stroke = float(rng.uniform(0.2, 1.0))
            joints.append(Joint("prismatic", length, lower=0.0, upper=stroke, parent=parent, mount=mount))
    parents = set(joint_parents(joints))
    leaves = [i for i in range(n) if i not in parents]
    tips = tuple((i, 1.0 / len(leaves)) for i in leaves)
    axle_offset = float(rng.uniform(-0.3, 0.3))
    lower = np.array([-math.pi if j.lower is None else j.lower for j in joints])
    upper = np.array([math.pi if j.upper is None else j.upper for j in joints])
    middle, half = 0.5 * (lower + upper), 0.25 * (upper - lower)
    while True:
        q_star = rng.uniform(middle - half, middle + half)
        try:
            robot = RobotDescription(
                joints=tuple(joints), q_star=tuple(q_star.tolist()), axle_offset=axle_offset, tips=tips, name="random"
            )
        except ValueError:
            continue
        if robot.kinematics.jpinv_norm(q_star) < 50.0:
            return robot


def random_robot_env(seed: int, max_episode_steps: int = 1200):
    """A kinematic reach env over :func:`random_robot` seeded with ``seed``.

    Set-points lie 1 m to ``reach + 4`` m from the end effector, so a
    far-reaching arm is not timed out by distance alone.
    """
    import gymnasium as gym

    robot = random_robot(np.random.default_rng(seed))
    return gym.make(
        "mobman/Reach3R-v0",
        robot=robot,
        backend="kinematic",
        init_margin=0.1,
        goal_distance=(1.0, robot.reach + 4.0),
        max_episode_steps=max_episode_steps,
    )


def hold_drifts(modes, ee_positions) -> dict[str, float]:
    """Largest end-effector displacement within one interval of each of the modes m and p [m].

    Parameters
    ----------
    modes:
        ``sigma`` under which action ``k`` was taken, length ``K``.
    ee_positions:
        ``p_e`` before action ``k`` and after the last, shape ``(K + 1, 2)``.

    An interval is a maximal run of steps in one mode; its drift is the
    largest ``||p_e(k) - p_e(first)||`` up to the state after its last
    action, so it counts motion that accumulates over the interval, not only
    per step.  Modes never visited report 0.
    """
    ee = np.asarray(ee_positions, dtype=float)
    worst = {"m": 0.0, "p": 0.0}
    if not len(modes):
        return worst
    labels = np.asarray(modes, dtype=object)
    starts = [0, *(np.flatnonzero(labels[1:] != labels[:-1]) + 1).tolist()]
    ends = [*starts[1:], len(modes)]
    for first, last in zip(starts, ends):  # one interval: actions first .. last - 1
        mode = modes[first]
        if mode in worst:
            segment = ee[first : last + 1]
            worst[mode] = max(worst[mode], float(np.max(np.linalg.norm(segment - segment[0], axis=1))))
    return worst


@dataclass
class StudyResult:
    """Outcome of one (env id, controller) study."""

    env_id: str
    controller: str
    starts: int
    successes: int
    margin_violations: int
    jpinv_violations: int
    times: list[float]
    seconds: float
    min_margin: float = math.inf
    max_task_space_jpinv: float = 0.0
    backend: str = "kinematic"
    cycling_failures: int = 0  # failures whose last 10 s alternate m and p without e
    stuck_in_p_failures: int = 0  # failures whose last 10 s are all p
    max_m_drift: float = 0.0  # largest end-effector drift within one m-interval [m]
    max_p_drift: float = 0.0  # the same within one p-interval [m]

    @property
    def success_rate(self) -> float:
        return self.successes / self.starts

    def wilson(self, z: float = 1.96) -> tuple[float, float]:
        """95 % Wilson score interval of the success rate."""
        n, p = self.starts, self.success_rate
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        return max(0.0, centre - half), min(1.0, centre + half)


def study(env_id: str, controller: str, starts: int, seed: int = 0, **env_kwargs) -> StudyResult:
    """Run ``controller`` from ``starts`` seeded initial conditions of ``env_id`` (kinematic backend)."""
    env_kwargs.setdefault("backend", "kinematic")
    probe = gym.make(env_id, **env_kwargs)
    policy = controllers.make(controller, probe)
    params: Any = getattr(policy, "params", None)
    eps_e = params.eps_e if hasattr(policy, "params") else cast(MobileManipulatorEnv, probe.unwrapped).epsilon
    rho = params.rho if hasattr(policy, "params") else cast(MobileManipulatorEnv, probe.unwrapped).rho
    env = gym.make(env_id, init_margin=eps_e, **env_kwargs)
    dt = cast(MobileManipulatorEnv, env.unwrapped).dt
    successes = margin_violations = jpinv_violations = cycling = stuck = 0
    window = max(1, round(10.0 / dt))
    min_margin, max_jpinv = math.inf, 0.0
    drifts = {"m": 0.0, "p": 0.0}
    times: list[float] = []
    began = time.perf_counter()
    for episode in range(starts):
        observation, info = env.reset(seed=seed + episode)
        state, start = None, np.array([True])
        steps = 0
        recent: list[str | None] = []
        modes: list[str | None] = []
        ee = [info["ee_pos"]]
        while True:
            action, state = policy.predict(observation, state, start)
            start = np.array([False])
            description = policy.describe(state)[0]
            task_space = description["task_space"]
            recent.append(description["mode"])
            modes.append(description["mode"])
            if len(recent) > window:
                del recent[0]
            observation, _, terminated, truncated, info = env.step(action)
            steps += 1
            ee.append(info["ee_pos"])
            margin_violations += info["joint_margin"] < eps_e
            jpinv_violations += task_space and info["jpinv_norm"] > rho
            min_margin = min(min_margin, info["joint_margin"])
            if task_space:
                max_jpinv = max(max_jpinv, info["jpinv_norm"])
            if terminated or truncated:
                break
        for mode, drift in hold_drifts(modes, ee).items():
            drifts[mode] = max(drifts[mode], drift)
        if info["is_success"]:
            successes += 1
            times.append(steps * dt)
        elif {"m", "p"} <= set(recent) and "e" not in recent:
            cycling += 1
        elif set(recent) == {"p"}:
            stuck += 1
    return StudyResult(
        env_id,
        controller,
        starts,
        successes,
        margin_violations,
        jpinv_violations,
        times,
        time.perf_counter() - began,
        min_margin,
        max_jpinv,
        env_kwargs["backend"],
        cycling,
        stuck,
        drifts["m"],
        drifts["p"],
    )


def format_result(result: StudyResult) -> str:
    low, high = result.wilson()
    times = np.array(result.times) if result.times else np.array([math.nan])
    return (
        f"| {result.env_id} | {result.backend} | {result.controller} | {result.successes}/{result.starts} "
        f"({100 * result.success_rate:.1f} %, CI {100 * low:.1f}-{100 * high:.1f}) | "
        f"{result.margin_violations} | {result.min_margin:.3f} | {result.jpinv_violations} | "
        f"{result.max_task_space_jpinv:.2f} | {result.cycling_failures} / {result.stuck_in_p_failures} / "
        f"{result.starts - result.successes - result.cycling_failures - result.stuck_in_p_failures} | "
        f"{np.median(times):.1f} / {np.percentile(times, 99):.1f} / {np.max(times):.1f} | "
        f"{1e3 * result.max_m_drift:.2g} / {1e3 * result.max_p_drift:.2g} | {result.seconds:.0f} |"
    )


HEADER = (
    "| env | backend | controller | reached | steps d < eps^e | min d(q, F^c) | task-space steps ‖J†‖ > rho | "
    "max task-space ‖J†‖ | failures: m-p cycling / stuck in p / other | "
    "time to goal median / p99 / max [s] | max p_e drift per m- / p-interval [mm] | wall [s] |\n"
    "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m mobman.controllers.convergence", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--env", action="append", help="env id (repeatable); default: the three reach presets")
    parser.add_argument(
        "--controller", action="append", help="controller name (repeatable); default: hybrid and hybrid-paper"
    )
    parser.add_argument("--starts", type=positive_int, default=1000, help="initial conditions per env id")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="first seed")
    parser.add_argument("--backend", default="kinematic", choices=("kinematic", "pymunk"), help="simulator backend")
    args = parser.parse_args(argv)
    names = args.controller or ["hybrid", "hybrid-paper"]
    for name in names:
        if name not in controllers.CONTROLLERS:
            parser.error(f"unknown controller {name!r}; choose from {sorted(controllers.CONTROLLERS)}")
    env_ids = args.env or list(DEFAULT_ENVS)
    for env_id in env_ids:
        if env_id not in gym.registry:
            parser.error(f"unknown env id {env_id!r}")
    print(HEADER)
    for env_id in env_ids:
        for name in names:
            print(format_result(study(env_id, name, args.starts, args.seed, backend=args.backend)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
