"""Benchmark of the harness: wall time of a full evaluation and its overhead over the bare loop.

``python benchmarks/harness_overhead.py [--episodes 1000] [--workers 2] [--policy hybrid] [--env ID]``

Two measurements, each against a peer measured in the same run:

1. **Full run**: :func:`mobman.eval.runner.evaluate` of ``--episodes``
   episodes with ``--workers`` processes into a temporary folder (suite
   generation, records, metrics, log, summary; no report), against the bare
   ``reset / predict / step`` loop over the same initial conditions in a pool
   of the same size.
2. **Per-episode overhead**, in one process (no start-up costs): the harness
   episode (:func:`~mobman.eval.runner.run_episode` plus
   :func:`~mobman.eval.metrics.episode_metrics`) against the bare loop, the
   two interleaved episode by episode over ``--overhead-episodes`` starts so
   that load changes on the machine hit both alike.  With ``--repeats R``
   each start is played ``R`` times by both and the fastest of each is kept,
   which drops the time lost to other processes on a shared machine.

The kinematic backend is used unless ``--env-kwargs`` says otherwise.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Sequence

import numpy as np

from mobman.envs.arguments import non_negative_int, parse_assignments, positive_int
from mobman.envs.ids import make_env
from mobman.eval.metrics import MetricContext, episode_metrics
from mobman.eval.policies import PolicySpec, build_policy, parse_policy
from mobman.eval.runner import evaluate, run_episode
from mobman.eval.suite import InitialCondition, generate_suite


def bare_episode(env, policy, condition: InitialCondition) -> int:
    """The loop without the harness: reset, then predict / step until the episode ends; returns its steps."""
    observation, _ = env.reset(seed=condition.seed, options=condition.reset_options())
    state, start = None, np.array([True])
    steps = 0
    while True:
        action, state = policy.predict(observation, state=state, episode_start=start, deterministic=True)
        start = np.array([False])
        observation, _, terminated, truncated, _ = env.step(action)
        steps += 1
        if terminated or truncated:
            return steps


_BARE: dict = {}


def _bare_init(env_id: str, env_kwargs: dict, spec: dict) -> None:
    env = make_env(env_id, env_kwargs)
    _BARE.update(env=env, policy=build_policy(PolicySpec.from_json(spec), env))


def _bare_chunk(conditions: list[dict]) -> int:
    return sum(bare_episode(_BARE["env"], _BARE["policy"], InitialCondition.from_json(c)) for c in conditions)


def bare_pool(env_id: str, env_kwargs: dict, spec: PolicySpec, conditions, workers: int) -> tuple[float, int]:
    """Wall time [s] and total steps of the bare loop over ``conditions`` in a ``spawn`` pool."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    size = max(1, min(64, math.ceil(len(conditions) / (8 * workers))))
    chunks = [[c.to_json() for c in conditions[i : i + size]] for i in range(0, len(conditions), size)]
    began = time.perf_counter()
    with ProcessPoolExecutor(
        workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_bare_init,
        initargs=(env_id, env_kwargs, spec.to_json()),
    ) as executor:
        steps = sum(executor.map(_bare_chunk, chunks))
    return time.perf_counter() - began, steps


def overhead(env_id: str, env_kwargs: dict, spec: PolicySpec, conditions, repeats: int = 1) -> tuple[float, float, int]:
    """Seconds spent in bare and in harness episodes, interleaved, and the steps of one pass.

    Each start is played ``repeats`` times by both loops; the fastest play of
    each counts.
    """
    env = make_env(env_id, env_kwargs)
    policy = build_policy(spec, env)
    context = MetricContext.from_env(env)
    bare = harness = 0.0
    steps = 0
    clock = time.perf_counter
    for k, condition in enumerate(conditions):
        bare_times, harness_times = [], []
        for _ in range(repeats):
            # alternate which goes first, so cache warmth favours neither
            for first in (True, False) if k % 2 == 0 else (False, True):
                began = clock()
                if first:
                    episode_steps = bare_episode(env, policy, condition)
                    bare_times.append(clock() - began)
                else:
                    episode_metrics(run_episode(env, policy, condition), context)
                    harness_times.append(clock() - began)
        steps += episode_steps
        bare += min(bare_times)
        harness += min(harness_times)
    env.close()
    return bare, harness, steps


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python benchmarks/harness_overhead.py", description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="mobman/Reach3R-v0")
    parser.add_argument("--env-kwargs", nargs="+", default=["backend=kinematic"], metavar="KEY=VALUE")
    parser.add_argument("--policy", default="hybrid")
    parser.add_argument("--episodes", type=positive_int, default=1000)
    parser.add_argument("--overhead-episodes", type=positive_int, default=100)
    parser.add_argument(
        "--repeats", type=positive_int, default=3, help="plays of each start when measuring the overhead"
    )
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--seed", type=non_negative_int, default=0)
    args = parser.parse_args(argv)
    try:
        env_kwargs = parse_assignments(args.env_kwargs, "--env-kwargs")
        spec = parse_policy(args.policy)
    except ValueError as error:
        parser.error(str(error))

    try:
        make_env(args.env, env_kwargs).close()
    except ValueError as error:
        parser.error(str(error))
    print(f"{args.env} {env_kwargs}, policy {spec.label}, {args.workers} workers")
    with tempfile.TemporaryDirectory() as out:
        began = time.perf_counter()
        evaluate(
            args.env,
            [spec],
            args.episodes,
            out,
            seed=args.seed,
            env_kwargs=env_kwargs,
            workers=args.workers,
            progress=False,
            command=["benchmark"],
        )
        harness_wall = time.perf_counter() - began
    suite = generate_suite(args.env, max(args.episodes, args.overhead_episodes), args.seed, env_kwargs)
    bare_wall, steps = bare_pool(args.env, env_kwargs, spec, suite.conditions[: args.episodes], args.workers)
    print(f"full run, {args.episodes} episodes ({steps} steps):")
    print(f"  harness (suite, records, metrics, log, summary)  {harness_wall:8.2f} s")
    print(f"  bare reset/predict/step loop, same pool size      {bare_wall:8.2f} s")
    print(f"  ratio harness / bare                              {harness_wall / bare_wall:8.3f}")

    conditions = suite.conditions[: args.overhead_episodes]
    bare, harness, steps = overhead(args.env, env_kwargs, spec, conditions, args.repeats)
    print(
        f"per-episode overhead, one process, {len(conditions)} episodes interleaved ({steps} steps each pass, "
        f"fastest of {args.repeats}):"
    )
    print(f"  bare loop        {bare:7.3f} s  ({1e6 * bare / steps:6.1f} us/step)")
    print(f"  harness episode  {harness:7.3f} s  ({1e6 * harness / steps:6.1f} us/step)")
    print(f"  overhead         {100.0 * (harness / bare - 1.0):6.1f} %  ({1e6 * (harness - bare) / steps:.1f} us/step)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
