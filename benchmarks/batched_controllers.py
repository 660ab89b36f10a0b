"""Measure every controller's ``predict`` one row at a time against one batched call, in microseconds per row.

Usage::

    python benchmarks/batched_controllers.py [--id ID] [--sizes 1 64 1024 4096] [--small-sizes 1 2 4 8 16 32]
                                             [--steps K] [--repeats R] [--single-rows M] [--controllers ...]
                                             [--cpu-time]

For each controller the native vector env (``gym.make_vec(id, num_envs=max(sizes),
vectorization_mode="vector_entry_point")``, kinematic backend) is driven by
the controller's own batched ``predict`` for a warm-up of ``--steps`` control
steps, and the next ``--steps`` observations, states and episode starts are
recorded, so the rows sit in the modes a rollout visits (the hybrid
controller's e, m, p and t in their natural mix).  On those records:

* single-row: ``predict(observation[i], state[i:i+1], episode_start[i:i+1])``
  for the first ``min(N, --single-rows)`` rows of each record (the Python
  path: the same kernels on Python floats);
* batched: ``predict(observations[:N], state[:N], episode_start[:N])``
  (the compiled loops of :mod:`mobman.controllers.batched` from
  ``BATCH_THRESHOLD`` rows on, below it the Python path row by row).

Both are microseconds per row per action, the best of ``--repeats`` rounds,
measured in the same run; the ratio is single over batched.  A second table
shows where the compiled loops pay off: a batch of N rows (``--small-sizes``)
through the Python path (row by row) and through the compiled loops, the
threshold set aside for the measurement.  ``--cpu-time`` times with the
process's CPU clock instead of the wall clock, for a machine shared with
other work (one thread: the two agree on an idle machine).  The first
batched call of each controller is made before any clock starts (compiling,
or reading numba's cache), and its cost is printed apart.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import gymnasium as gym
import numpy as np

import mobman.controllers as controllers
import mobman.controllers.base as policy_base
import mobman.envs  # noqa: F401  (registers the ids)
from mobman.controllers.base import BATCH_THRESHOLD
from mobman.envs.arguments import positive_int

#: The clock every figure is timed with (``--cpu-time`` sets the process's CPU clock).
clock = time.perf_counter

#: The project's aim for the batched hybrid controller at N = 4,096 [us per row per action].
AIM_US_PER_ROW = 2.0


def record(name: str, env_id: str, rows: int, steps: int, seed: int = 0) -> tuple[object, list[tuple]]:
    """The controller and ``steps`` records ``(observations, state, episode_start)`` after a warm-up of ``steps``."""
    vector = gym.make_vec(
        env_id, num_envs=rows, vectorization_mode="vector_entry_point", backend="kinematic", init_margin=0.1
    )
    policy = controllers.make(name, gym.make(env_id, backend="kinematic"))
    observations, _ = vector.reset(seed=seed)
    state, start = None, np.ones(rows, dtype=bool)
    records = []
    for step in range(2 * steps):
        if step >= steps:
            records.append((observations, None if state is None else state.copy(), start.copy()))
        actions, state = policy.predict(observations, state, start)
        observations, _, terminated, truncated, _ = vector.step(actions)
        start = terminated | truncated
    vector.close()
    return policy, records


def _rows(observations, count: int):
    if isinstance(observations, dict):
        return {key: value[:count] for key, value in observations.items()}
    return observations[:count]


def _row(observations, row: int):
    if isinstance(observations, dict):
        return {key: value[row] for key, value in observations.items()}
    return observations[row]


def _state_rows(policy, state, count: int) -> np.ndarray:
    if state is None:
        return np.tile(policy.initial_state(), (count, 1))
    return state[:count]


def time_single(policy, records, count: int, repeats: int) -> float:
    """Best-of-``repeats`` microseconds per row of one ``predict`` per row."""
    best = float("inf")
    for _ in range(repeats):
        calls = 0
        began = clock()
        for observations, state, start in records:
            state = _state_rows(policy, state, count)
            for row in range(count):
                policy.predict(_row(observations, row), state[row : row + 1], start[row : row + 1])
                calls += 1
        best = min(best, (clock() - began) / calls)
    return 1e6 * best


def time_batched(policy, records, count: int, repeats: int) -> float:
    """Best-of-``repeats`` microseconds per row of one ``predict`` on ``count`` rows."""
    prepared = [(_rows(o, count), _state_rows(policy, s, count), e[:count]) for o, s, e in records]
    best = float("inf")
    for _ in range(repeats):
        began = clock()
        for observations, state, start in prepared:
            policy.predict(observations, state, start)
        best = min(best, (clock() - began) / (len(prepared) * count))
    return 1e6 * best


def time_batched_through(policy, records, count: int, repeats: int, threshold: int) -> float:
    """:func:`time_batched` with ``BATCH_THRESHOLD`` set to ``threshold`` for the measurement."""
    try:
        policy_base.BATCH_THRESHOLD = threshold
        return time_batched(policy, records, count, repeats)
    finally:
        policy_base.BATCH_THRESHOLD = BATCH_THRESHOLD


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="benchmarks/batched_controllers.py", description=__doc__.split("\n")[0])
    parser.add_argument("--id", default="mobman/Reach3R-v0")
    parser.add_argument("--sizes", type=positive_int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--steps", type=positive_int, default=10, help="warm-up steps, then recorded steps")
    parser.add_argument("--repeats", type=positive_int, default=3, help="timing rounds, best kept")
    parser.add_argument("--small-sizes", type=positive_int, nargs="+", default=[1, 2, 4, 8, 16, 32])
    parser.add_argument("--single-rows", type=positive_int, default=256, help="rows timed one at a time per record")
    parser.add_argument(
        "--controllers", nargs="+", default=list(controllers.CONTROLLERS), choices=controllers.CONTROLLERS
    )
    parser.add_argument("--cpu-time", action="store_true", help="time with the process's CPU clock")
    args = parser.parse_args(argv)
    global clock
    clock = time.process_time if args.cpu_time else time.perf_counter
    if args.id not in gym.registry:
        parser.error(f"unknown env id {args.id!r}")
    sizes = sorted(set(args.sizes))
    print(
        f"{args.id}, kinematic backend: {args.steps} recorded steps after {args.steps} warm-up steps, best of "
        f"{args.repeats}, {'CPU' if args.cpu_time else 'wall'} clock; BATCH_THRESHOLD = {BATCH_THRESHOLD}; "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    print("| controller | N | single-row us/row | batched us/row | single / batched |")
    print("| --- | --- | --- | --- | --- |")
    first_use, recorded, figures = {}, {}, {}
    for name in args.controllers:
        began = time.perf_counter()
        policy, records = recorded[name] = record(name, args.id, max(sizes + args.small_sizes), args.steps)
        first_use[name] = time.perf_counter() - began
        for count in sizes:
            single = time_single(policy, records, min(count, args.single_rows), args.repeats)
            batched = figures[name, count] = time_batched(policy, records, count, args.repeats)
            print(f"| {name} | {count} | {single:.2f} | {batched:.3f} | {single / batched:.1f} |")
    print()
    print("| controller | N | batch row by row us/row | batch compiled us/row | row by row / compiled |")
    print("| --- | --- | --- | --- | --- |")
    for name, (policy, records) in recorded.items():
        for count in sorted(set(args.small_sizes)):
            python = time_batched_through(policy, records, count, args.repeats, threshold=count + 1)
            compiled = time_batched_through(policy, records, count, args.repeats, threshold=1)
            print(f"| {name} | {count} | {python:.2f} | {compiled:.3f} | {python / compiled:.1f} |")
    print("Recording (first batched use included: compiling or reading the cache, and the rollout):")
    print(", ".join(f"{name} {seconds:.1f} s" for name, seconds in first_use.items()))
    if ("hybrid", 4096) in figures:
        batched = figures["hybrid", 4096]
        verdict = "within" if batched <= AIM_US_PER_ROW else "above"
        print(f"hybrid at N = 4096: {batched:.2f} us per row per action, {verdict} the aim of {AIM_US_PER_ROW:g} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
