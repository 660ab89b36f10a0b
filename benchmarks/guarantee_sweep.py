"""Sweep the hybrid controller's guarantees over seeded starts, per preset and on random robots.

For each reach preset (kinematic backend, starts from the env's own sampling
with ``d(q, F^c) >= eps^e``) it prints: the share of starts that reach the
set-point, the largest one-step change of a normalised action per mode (the
mode of the later step; the bound of the hybrid module docstring is 0.3 at
dt = 0.05 s), the largest end-effector drift within one m- and one
p-interval, the smallest ``d(q, F^c)``, the largest ``||J^dagger||`` under
task-space control, the number of each switch ``sigma -> t -> varsigma`` and
the number of forbidden switches (a mode change that skips t, or a
transition the paper does not allow).

Then random robots (:func:`mobman.controllers.convergence.random_robot`,
2-5 joints, revolute and prismatic, offset mounts): each is refused by
``controllers.make`` with a message naming ``q*`` or driven from several
starts; the check is that at least 99.5 % of the driven starts reach the
set-point.

``--batched`` runs every start of an id as one batch: the native vector env
and the hybrid controller's batched ``predict`` (the same kernels as one
episode at a time), so 10,000 starts per id take seconds; the path ids are
swept too, where "reached" is the end of the path within the tolerance.

Usage::

    python benchmarks/guarantee_sweep.py                      # 200 starts per preset, 20 robots x 10 starts
    python benchmarks/guarantee_sweep.py --starts 50 --robots 5
    python benchmarks/guarantee_sweep.py --batched --starts 10000 --robots 0
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter

import gymnasium as gym
import numpy as np

import mobman.controllers as controllers
import mobman.envs  # noqa: F401
from mobman.controllers.convergence import DEFAULT_ENVS, hold_drifts, random_robot_env
from mobman.envs.arguments import non_negative_int, positive_int

ALLOWED = {("e", "m"), ("m", "e"), ("m", "p"), ("p", "m")}
#: Share of driven random-robot starts that must reach the set-point.
REQUIRED_SHARE = 0.995


def episode(policy, env, seed: int, options=None) -> dict:
    """One closed-loop episode: per-step modes, transitions, actions and the info the sweep reads."""
    observation, info = env.reset(seed=seed, options=options)
    state, start = None, np.array([True])
    modes, transitions, actions, ee = [], [], [], [info["ee_pos"]]
    margins, jpinv_task = [info["joint_margin"]], []
    while True:
        action, state = policy.predict(observation, state, start)
        start = np.array([False])
        description = policy.describe(state)[0]
        modes.append(description["mode"])
        transitions.append(description["transition"])
        actions.append(np.asarray(action, dtype=float))
        observation, _, terminated, truncated, info = env.step(action)
        ee.append(info["ee_pos"])
        margins.append(info["joint_margin"])
        if description["task_space"]:
            jpinv_task.append(info["jpinv_norm"])
        if terminated or truncated:
            break
    return {
        "modes": modes,
        "transitions": transitions,
        "actions": np.array(actions),
        "ee": np.array(ee),
        "min_margin": float(min(margins)),
        "max_task_jpinv": float(max(jpinv_task, default=0.0)),
        "success": bool(info["is_success"]),
    }


def switches(modes, transitions) -> tuple[Counter, int]:
    """Counts of each ``sigma -> t -> varsigma`` and of forbidden switches in one episode."""
    counts: Counter = Counter()
    forbidden = 0
    for k in range(1, len(modes)):
        before, after = modes[k - 1], modes[k]
        if after == "t" and (before != "t" or transitions[k] != transitions[k - 1]):
            counts[transitions[k]] += 1
            if transitions[k] not in ALLOWED or (before != "t" and before != transitions[k][0]):
                forbidden += 1
        elif before != after and "t" not in (before, after):
            forbidden += 1  # a direct switch
    return counts, forbidden


def sweep_preset(env_id: str, starts: int, seed: int) -> str:
    probe = gym.make(env_id, backend="kinematic")
    policy = controllers.make("hybrid", probe)
    env = gym.make(env_id, backend="kinematic", init_margin=policy.params.eps_e)
    successes, forbidden = 0, 0
    jumps = {"e": 0.0, "m": 0.0, "p": 0.0, "t": 0.0}
    drifts = {"m": 0.0, "p": 0.0}
    min_margin, max_jpinv = math.inf, 0.0
    counts: Counter = Counter()
    began = time.perf_counter()
    for k in range(starts):
        result = episode(policy, env, seed + k)
        successes += result["success"]
        steps = np.abs(np.diff(result["actions"], axis=0)).max(axis=1) if len(result["actions"]) > 1 else []
        for index, jump in enumerate(steps):
            mode = result["modes"][index + 1]
            jumps[mode] = max(jumps[mode], float(jump))
        for mode, drift in hold_drifts(result["modes"], result["ee"]).items():
            drifts[mode] = max(drifts[mode], drift)
        min_margin = min(min_margin, result["min_margin"])
        max_jpinv = max(max_jpinv, result["max_task_jpinv"])
        episode_counts, episode_forbidden = switches(result["modes"], result["transitions"])
        counts += episode_counts
        forbidden += episode_forbidden
    figures = {
        "jumps": jumps,
        "drifts": drifts,
        "min_margin": min_margin,
        "max_jpinv": max_jpinv,
        "counts": counts,
        "forbidden": forbidden,
    }
    return table_row(env_id, successes, starts, policy, figures, [f"{time.perf_counter() - began:.0f}"])


def table_row(env_id: str, reached: int, starts: int, policy, figures: dict, tail: list[str]) -> str:
    """One row of the sweep's table from its figures, ending with the cells ``tail``."""
    jumps, drifts, counts, params = figures["jumps"], figures["drifts"], figures["counts"], policy.params
    switch_text = ", ".join(f"{a}->{b}: {counts[(a, b)]}" for a, b in sorted(ALLOWED))
    cells = [
        env_id,
        f"{reached}/{starts}",
        " / ".join(f"{jumps[m]:.3f}" for m in ("e", "m", "p", "t")),
        f"{1e3 * drifts['m']:.2g} / {1e3 * drifts['p']:.2g}",
        f"{figures['min_margin']:.3f} (eps^e {params.eps_e:g})",
        f"{figures['max_jpinv']:.2f} (rho {params.rho:g})",
        switch_text,
        str(figures["forbidden"]),
        *tail,
    ]
    return "| " + " | ".join(cells) + " |"


def sweep_random_robots(robots: int, starts: int, seed: int, batched: bool = False) -> tuple[str, bool]:
    """Drive each random robot from ``starts`` seeds (``0 .. starts - 1``); ``batched``: all of a robot's at once."""
    refused, driven, reached = 0, 0, 0
    lines = []
    for k in range(robots):
        env = random_robot_env(seed + k)
        robot = env.unwrapped.robot
        try:
            policy = controllers.make("hybrid", env)
        except ValueError as error:
            refused += 1
            lines.append(f"- robot {seed + k} ({robot.n} joints): refused: {error}")
            continue
        if batched:
            kwargs = {**env.spec.kwargs, "max_episode_steps": env.spec.max_episode_steps}
            envs = gym.make_vec(env.spec.id, num_envs=starts, vectorization_mode="vector_entry_point", **kwargs)
            wins = int(run_batch(policy, envs, list(range(starts)))["success"].sum())
        else:
            wins = sum(episode(policy, env, start)["success"] for start in range(starts))
        driven += starts
        reached += wins
        lines.append(f"- robot {seed + k} ({robot.n} joints): {wins}/{starts}")
    share = reached / driven if driven else 1.0
    passed = share >= REQUIRED_SHARE
    lines.append(
        f"\nrandom robots: {refused} of {robots} refused; driven starts reaching the set-point {reached}/{driven} "
        f"({100 * share:.1f} %, needs >= {100 * REQUIRED_SHARE:.1f} %): {'PASS' if passed else 'FAIL'}"
    )
    return "\n".join(lines), passed


#: The ids the batched sweep covers by default: the reach presets and the path ids.
BATCHED_ENVS = (*DEFAULT_ENVS, "mobman/PathFollow3R-v0", "mobman/PathFollowDualArm-v0")


def sweep_batched(env_id: str, starts: int, seed: int) -> str:
    """:func:`sweep_preset`'s row for ``starts`` seeded starts run as one batch (start ``k`` seeded ``seed + k``)."""
    probe = gym.make(env_id, backend="kinematic")
    policy = controllers.make("hybrid", probe)
    envs = gym.make_vec(
        env_id,
        num_envs=starts,
        vectorization_mode="vector_entry_point",
        backend="kinematic",
        init_margin=policy.params.eps_e,
    )
    figures = run_batch(policy, envs, [seed + k for k in range(starts)])
    return format_batched(env_id, starts, policy, figures)


def run_batch(policy, envs, seeds: list[int]) -> dict:
    """Drive every row of ``envs`` from its seed to the end of its first episode; the sweep's figures."""
    from mobman.controllers.hybrid import _FROM, _MODE, _STEPS, _TO, MODES, E, T

    starts = len(seeds)
    dt = envs.unwrapped.dt
    began = time.perf_counter()
    observation, info = envs.reset(seed=seeds)
    active = np.ones(starts, dtype=bool)
    start = np.ones(starts, dtype=bool)
    state = None
    previous_action = previous_mode = previous_pair = anchor = None
    jumps = dict.fromkeys(MODES, 0.0)
    drifts = {"m": 0.0, "p": 0.0}
    min_margin = float(np.min(info["joint_margin"]))
    max_jpinv = 0.0
    counts: Counter = Counter()
    forbidden = 0
    success = np.zeros(starts, dtype=bool)
    steps = np.zeros(starts, dtype=np.int64)
    ee = info["ee_pos"].copy()
    while active.any():
        action, state = policy.predict(observation, state, start)
        start = np.zeros(starts, dtype=bool)
        mode = state[:, _MODE].astype(int)
        law = np.where(state[:, _STEPS] < policy.half_steps, state[:, _FROM], state[:, _TO]).astype(int)
        task_space = np.where(mode == T, law == E, mode == E)
        if previous_action is None:
            anchor = ee.copy()
        else:
            jump = np.abs(action - previous_action).max(axis=1)
            for index, name in enumerate(MODES):
                chosen = active & (mode == index)
                if chosen.any():
                    jumps[name] = max(jumps[name], float(jump[chosen].max()))
            changed = active & (mode != previous_mode)
            anchor[changed] = ee[changed]
            entering = changed & (mode == T)
            moved = changed & (mode != T) & (previous_mode != T)
            forbidden += int(moved.sum())
            pairs = state[entering][:, [_FROM, _TO]].astype(int)
            for (source, target), origin in zip(pairs.tolist(), previous_mode[entering].tolist()):
                pair = (MODES[source], MODES[target])
                counts[pair] += 1
                forbidden += pair not in ALLOWED or (origin != T and origin != source)
            steady_t = active & ~changed & (mode == T)
            switched = steady_t & ((state[:, _FROM] != previous_pair[:, 0]) | (state[:, _TO] != previous_pair[:, 1]))
            for source, target in state[switched][:, [_FROM, _TO]].astype(int).tolist():
                counts[(MODES[source], MODES[target])] += 1
        previous_action, previous_mode = action.copy(), mode
        previous_pair = state[:, [_FROM, _TO]].copy()
        observation, _, terminated, truncated, info = envs.step(action)
        ee = info["ee_pos"]
        for index in (1, 2):  # m, p: drift from the first state of the interval
            holding = active & (mode == index)
            if holding.any():
                drift = np.hypot(*(ee[holding] - anchor[holding]).T)
                drifts[MODES[index]] = max(drifts[MODES[index]], float(drift.max()))
        min_margin = min(min_margin, float(info["joint_margin"][active].min()))
        in_task = active & task_space
        if in_task.any():
            max_jpinv = max(max_jpinv, float(info["jpinv_norm"][in_task].max()))
        steps[active] += 1
        ended = active & (terminated | truncated)
        success[ended] = info["is_success"][ended]
        active &= ~ended
    return {
        "success": success,
        "times": steps[success] * dt,
        "jumps": jumps,
        "drifts": drifts,
        "min_margin": min_margin,
        "max_jpinv": max_jpinv,
        "counts": counts,
        "forbidden": forbidden,
        "wall": time.perf_counter() - began,
    }


def format_batched(env_id: str, starts: int, policy, figures: dict) -> str:
    """One row of the batched sweep's table: :func:`table_row` with the time to goal and the wall time."""
    times = figures["times"]
    tail = [f"{_largest(times):.1f} / {_largest(times, 99):.1f}", f"{figures['wall']:.1f}"]
    return table_row(env_id, int(figures["success"].sum()), starts, policy, figures, tail)


def _largest(values: np.ndarray, percentile: float = 100.0) -> float:
    return float(np.percentile(values, percentile)) if values.size else math.nan


BATCHED_HEADER = (
    "| env | reached | max one-step action change e / m / p / t | max p_e drift per m- / p-interval [mm] | "
    "min d(q, F^c) | max ||J†|| under task-space control | switches | forbidden | time to goal max / p99 [s] | "
    "wall [s] |\n"
    "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
)


HEADER = (
    "| env | reached | max one-step action change e / m / p / t | max p_e drift per m- / p-interval [mm] | "
    "min d(q, F^c) | max ||J†|| under task-space control | switches | forbidden | wall [s] |\n"
    "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python benchmarks/guarantee_sweep.py", description=__doc__.split("\n")[0])
    parser.add_argument("--env", action="append", help="env id (repeatable); default: the three reach presets")
    parser.add_argument("--starts", type=positive_int, default=200, help="seeded starts per preset")
    parser.add_argument("--robots", type=non_negative_int, default=20, help="random robots")
    parser.add_argument("--robot-starts", type=positive_int, default=10, help="starts per random robot")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="first seed")
    parser.add_argument("--batched", action="store_true", help="all starts of an id as one batch (path ids too)")
    args = parser.parse_args(argv)
    if args.batched:
        print(BATCHED_HEADER)
        for env_id in args.env or BATCHED_ENVS:
            print(sweep_batched(env_id, args.starts, args.seed), flush=True)
    else:
        print(HEADER)
        for env_id in args.env or DEFAULT_ENVS:
            print(sweep_preset(env_id, args.starts, args.seed), flush=True)
    if args.robots:
        text, passed = sweep_random_robots(args.robots, args.robot_starts, args.seed, batched=args.batched)
        print()
        print(text)
        return 0 if passed else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
