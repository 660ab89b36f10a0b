"""Measure env throughput, rendering rate, backend fidelity and (optionally) a long soak.

Usage::

    python benchmarks/env_speed.py [--steps N] [--repeats N] [--frames N] [--breakdown] [--fidelity]
                                   [--soak-steps N]

* Throughput: steps/s through ``gym.make`` with its default wrappers for every
  registered id on both backends, beside MuJoCo ``Reacher-v5`` and
  ``CartPole-v1`` measured in the same run, with ratios to ``Reacher-v5``;
  every env is measured in ``--repeats`` interleaved rounds and keeps its best
  round, so a burst of load from other processes does not skew one ratio.
* Rendering: ``rgb_array`` frames/s at 400x400.
* ``--fidelity``: largest end-effector, platform and joint differences
  between the pymunk and the exact kinematic backend under the same action
  sequences (independent uniform and smooth 0.2-1 Hz sinusoids, 5 s each),
  the lateral slip speed, how the difference grows as the motor force
  caps shrink, and how it grows as the solver budget (sub-steps x
  iterations) shrinks, beside what each budget costs.
* ``--soak-steps N``: N random steps spread over every id and both backends,
  counting non-finite observations or rewards and physics errors.
* ``--breakdown``: where one control step of ``mobman/Reach3R-v0`` on the
  pymunk backend spends its time (Chipmunk's sub-steps, the simulator's
  Python, the env's Python, the ``gym.make`` wrappers), beside the whole step
  of the kinematic backend and of ``Reacher-v5``, all in one run, and the
  per-step budget that twice Reacher-v5's rate leaves.
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time
from collections.abc import Callable
from typing import cast

import gymnasium as gym
import numpy as np

import mobman.envs
from mobman.envs.arguments import non_negative_int, positive_int
from mobman.envs.mobile_manipulator import MobileManipulatorEnv
from mobman.envs.pymunk_simulator import PymunkOptions

BACKENDS = ("kinematic", "pymunk")
REFERENCES = ("Reacher-v5", "CartPole-v1")
FIDELITY_STEPS = 100
FIDELITY_SEEDS = 5
#: (substeps, iterations) of the solver-budget sweep; the first is the default.
SOLVER_BUDGETS = ((4, 20), (4, 10), (2, 20), (2, 10), (1, 20))


def base_env(env: gym.Env) -> MobileManipulatorEnv:
    """The mobman env under ``env``'s wrappers."""
    return cast(MobileManipulatorEnv, env.unwrapped)


def action_shape(env: gym.Env) -> tuple[int, ...]:
    """The shape of ``env``'s (Box) actions."""
    shape = env.action_space.shape
    assert shape is not None, "mobman envs and the reference envs have Box actions"
    return shape


def steps_per_second(make, steps: int, seed: int) -> float:
    """Steps/s of ``env.step`` with pre-drawn actions (resets included, their time too)."""
    env = make()
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(1024)]
    env.reset(seed=seed)
    for action in actions[:100]:  # warm-up
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    start = time.perf_counter()
    for k in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[k & 1023])
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def throughput(steps: int, seed: int, repeats: int) -> None:
    """Best of ``repeats`` interleaved rounds per env: load from other processes only ever slows a round down."""
    print(f"throughput through gym.make (default wrappers), {steps} steps each, best of {repeats} interleaved rounds")
    makers: dict[str, Callable[[], gym.Env]] = {}
    for env_id in REFERENCES:
        try:
            gym.make(env_id).close()
        except (gym.error.Error, ImportError) as error:
            print(f"  {env_id:<32} unavailable ({error})")
            continue
        makers[env_id] = functools.partial(gym.make, env_id)
    for env_id in sorted(mobman.envs.ENV_IDS):
        for backend in BACKENDS:
            makers[f"{env_id} [{backend}]"] = functools.partial(gym.make, env_id, backend=backend)
    rates: dict[str, float] = {}
    for _ in range(repeats):
        for name, make in makers.items():
            rates[name] = max(rates.get(name, 0.0), steps_per_second(make, steps, seed))
    reacher = rates.get("Reacher-v5")
    for name, rate in rates.items():
        ratio = f"{rate / reacher:5.2f} x Reacher-v5" if reacher else ""
        print(f"  {name:<40} {rate:10,.0f} steps/s   {ratio}")


def microseconds(call, calls: int, repeats: int) -> float:
    """Fastest of ``repeats`` rounds of ``calls`` calls, in microseconds per call."""
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            call()
        best = min(best, (time.perf_counter() - start) / calls)
    return best * 1e6


def chipmunk_step(simulator, dt: float) -> None:
    """Only the solver: the Chipmunk sub-steps of one control step, without servos or read-back."""
    space, solve = simulator._handles[0], simulator._access.step  # rebound by every reset
    substeps = simulator.options.substeps
    for _ in range(substeps):
        solve(space, dt / substeps)


def episode_loop(env, actions, step):
    """A call that applies ``step`` to the next pre-drawn action and resets ``env`` after its time limit.

    ``step`` may return Gymnasium's 5-tuple; its ``terminated``/``truncated``
    end the episode early.
    """
    limit = env.spec.max_episode_steps if env.spec is not None else 600
    state = {"k": 0}

    def call():
        k = state["k"] + 1
        result = step(actions[k & 1023])
        if k == limit or (result is not None and (result[2] or result[3])):
            env.reset()
            k = 0
        state["k"] = k

    return call


def breakdown(steps: int, seed: int, repeats: int) -> None:
    """Time each layer of a pymunk control step and the peers' whole steps, interleaved in one run."""
    env_id = "mobman/Reach3R-v0"
    wrapped = gym.make(env_id)
    kinematic = gym.make(env_id, backend="kinematic")
    reacher = gym.make("Reacher-v5")
    env = base_env(wrapped)
    simulator = env.simulator
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (1024, *action_shape(wrapped))).astype(np.float32)
    inputs = [env._scaled_action(action) for action in actions]  # what the env hands the simulator
    for item in (wrapped, kinematic, reacher):
        item.reset(seed=seed)
    dt = env.dt
    substeps = simulator.options.substeps

    reacher_actions = [reacher.action_space.sample() for _ in range(1024)]
    calls = {
        "Reacher-v5, gym.make step": episode_loop(reacher, reacher_actions, reacher.step),
        f"{env_id} [kinematic], gym.make step": episode_loop(kinematic, actions, kinematic.step),
        f"{env_id} [pymunk], gym.make step": episode_loop(wrapped, actions, wrapped.step),
        "  env.unwrapped.step": episode_loop(wrapped, actions, env.step),
        "  simulator.step": episode_loop(wrapped, inputs, lambda u: simulator.step(u, dt)),
        f"  Chipmunk alone ({substeps} sub-steps x {simulator.options.iterations} iterations)": episode_loop(
            wrapped, actions, lambda _: chipmunk_step(simulator, dt)
        ),
    }
    times = {name: math.inf for name in calls}
    for _ in range(repeats):
        for name, call in calls.items():
            times[name] = min(times[name], microseconds(call, steps, 1))
    for item in (wrapped, kinematic, reacher):
        item.close()
    names = list(calls)
    whole, unwrapped, simulated, solver = (times[name] for name in names[2:])
    print(f"breakdown of one control step, {steps} steps per round, best of {repeats} interleaved rounds [us/step]")
    for name in names[:3]:
        print(f"  {name:<56} {times[name]:7.2f}")
    print(f"    Chipmunk sub-steps                                     {solver:7.2f}")
    print(f"    simulator Python (servos, drive, read-back, checks)    {simulated - solver:7.2f}")
    print(f"    env Python (action, kinematics, reward, obs, info)     {unwrapped - simulated:7.2f}")
    print(f"    gym.make wrappers (TimeLimit, OrderEnforcing, checker) {whole - unwrapped:7.2f}")
    budget = times[names[0]] / 2.0
    print(
        f"  2x Reacher-v5 leaves {budget:.2f} us per step: Chipmunk takes {solver / budget:.0%} of it and "
        f"the kinematic backend's whole step {times[names[1]] / budget:.0%}"
    )


def rendering(frames: int, seed: int) -> None:
    env = gym.make("mobman/ReachDualArm-v0", render_mode="rgb_array")
    env.reset(seed=seed)
    image = env.render()
    assert isinstance(image, np.ndarray), "rgb_array mode renders arrays"
    start = time.perf_counter()
    for k in range(frames):
        if k % 10 == 0:
            env.step(env.action_space.sample())
        env.render()
    elapsed = time.perf_counter() - start
    env.close()
    height, width, _ = image.shape
    print(f"rendering rgb_array {width}x{height}: {frames / elapsed:,.0f} frames/s ({frames} frames, dual-arm robot)")


def scripted_actions(n: int, steps: int, seed: int, kind: str) -> np.ndarray:
    """Normalised actions, shape ``(steps, n)``: uniform draws per step (``"random"``) or 0.2-1 Hz sinusoids."""
    rng = np.random.default_rng(seed)
    if kind == "random":
        return rng.uniform(-1.0, 1.0, (steps, n))
    t = np.arange(steps)[:, None] * 0.05
    return np.sin(2.0 * math.pi * rng.uniform(0.2, 1.0, n) * t + rng.uniform(0.0, 2.0 * math.pi, n))


def difference(env_id: str, kind: str, seed: int, steps: int, options=None) -> tuple[float, float, float, float]:
    """Largest ||p_e||, ||p_m|| and |q| differences [m, m, rad or m] and lateral slip speed [m/s] over a rollout.

    Both backends start from the same state and take the same ``kind`` of
    scripted actions (``"random"`` or ``"smooth"``, see :func:`scripted_actions`);
    ``options`` are the pymunk backend's.  A physics fault raises ``RuntimeError``
    rather than yielding a figure.
    """
    exact = gym.make(env_id, backend="kinematic")
    physics = gym.make(env_id, backend="pymunk", backend_options=options or {})
    robot = base_env(exact).robot
    start = {"base_pose": (0.3, -0.2, 0.4), "q": robot.q_star, "goal": (50.0, 50.0)}
    exact.reset(seed=seed, options=start)
    physics.reset(seed=seed, options=start)
    ee = base = joints = slip = 0.0
    for action in scripted_actions(robot.action_dim, steps, seed, kind):
        *_, info_exact = exact.step(action)
        *_, info = physics.step(action)
        if "physics_error" in info:
            raise RuntimeError(f"{env_id} with options {options or {}}: {info['physics_error']}")
        ee = max(ee, float(np.linalg.norm(info["ee_pos"] - info_exact["ee_pos"])))
        base = max(base, float(np.linalg.norm(info["base_pose"][:2] - info_exact["base_pose"][:2])))
        joints = max(joints, float(np.max(np.abs(robot.wrap(info["q"] - info_exact["q"])))))
        slip = max(slip, base_env(physics).simulator.lateral_slip_speed)
    exact.close()
    physics.close()
    return ee, base, joints, slip


def fidelity() -> None:
    nominal = PymunkOptions()
    print(
        f"fidelity: pymunk vs kinematic, {FIDELITY_STEPS} steps (5 s) x {FIDELITY_SEEDS} seeds, nominal options "
        f"substeps={nominal.substeps} iterations={nominal.iterations} drive_force={nominal.drive_force:g} N "
        f"drive_torque={nominal.drive_torque:g} N m joint_torque={nominal.joint_torque:g} N m "
        f"joint_force={nominal.joint_force:g} N"
    )
    print(
        f"  {'env':<26} {'actions':<8} {'max |dp_e| m':>13} {'max |dp_m| m':>13} {'max |dq|':>9} {'max slip m/s':>13}"
    )
    for env_id in ("mobman/Reach3R-v0", "mobman/ReachRPR-v0", "mobman/ReachDualArm-v0"):
        for kind in ("random", "smooth"):
            worst = np.max([difference(env_id, kind, s, FIDELITY_STEPS) for s in range(FIDELITY_SEEDS)], axis=0)
            print(f"  {env_id:<26} {kind:<8} {worst[0]:13.4f} {worst[1]:13.4f} {worst[2]:9.4f} {worst[3]:13.4f}")
    print("saturation: mobman/Reach3R-v0, smooth actions, max differences over 5 s x 5 seeds")
    sweeps = [("joint_torque", (500.0, 50.0, 10.0, 2.0, 0.5)), ("drive_force", (5000.0, 500.0, 50.0, 10.0))]
    for option, values in sweeps:
        for value in values:
            runs = [difference("mobman/Reach3R-v0", "smooth", s, FIDELITY_STEPS, {option: value}) for s in range(5)]
            worst = np.max(runs, axis=0)
            print(
                f"  {option}={value:<8g} max |dp_e| {worst[0]:.4f} m  max |dp_m| {worst[1]:.4f} m  "
                f"max |dq| {worst[2]:.4f}  max slip {worst[3]:.4f} m/s"
            )


def solver_budget(seed: int) -> None:
    """End-effector difference to the exact model and Chipmunk's cost per control step, per solver budget."""
    print("solver budget: mobman/Reach3R-v0, max |dp_e| over 5 s x 5 seeds, Chipmunk us per control step")
    for substeps, iterations in SOLVER_BUDGETS:
        options = {"substeps": substeps, "iterations": iterations}
        worst = {
            kind: max(difference("mobman/Reach3R-v0", kind, s, FIDELITY_STEPS, options)[0] for s in range(5))
            for kind in ("random", "smooth")
        }
        env = gym.make("mobman/Reach3R-v0", backend_options=options)
        env.reset(seed=seed)
        simulator, dt = base_env(env).simulator, base_env(env).dt
        cost = microseconds(functools.partial(chipmunk_step, simulator, dt), 5000, 3)
        env.close()
        print(
            f"  substeps={substeps} iterations={iterations:<3} Chipmunk {cost:5.2f} us   "
            f"max |dp_e| random {worst['random']:.4f} m  smooth {worst['smooth']:.4f} m"
        )


def soak(total: int, seed: int) -> None:
    runs = [(env_id, backend) for env_id in sorted(mobman.envs.ENV_IDS) for backend in BACKENDS]
    per_run = math.ceil(total / len(runs))
    rng = np.random.default_rng(seed)
    non_finite = physics_errors = episodes = steps = 0
    start = time.perf_counter()
    for env_id, backend in runs:
        env = gym.make(env_id, backend=backend)
        pool = rng.uniform(-1.5, 1.5, (4096, *action_shape(env))).astype(np.float32)
        env.reset(seed=seed)
        for k in range(per_run):
            observation, reward, terminated, truncated, info = env.step(pool[k & 4095])
            values = (
                np.concatenate([np.ravel(v) for v in observation.values()])
                if isinstance(observation, dict)
                else observation
            )
            if not (np.all(np.isfinite(values)) and math.isfinite(reward)):
                non_finite += 1
            if "physics_error" in info:
                physics_errors += 1
            if terminated or truncated:
                episodes += 1
                env.reset()
        steps += per_run
        env.close()
    elapsed = time.perf_counter() - start
    print(
        f"soak: {steps:,} random steps over {len(runs)} (id, backend) pairs, {episodes:,} episodes, "
        f"{elapsed:.1f} s: {non_finite} non-finite steps, {physics_errors} physics errors"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python benchmarks/env_speed.py", description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=positive_int, default=20_000, help="steps per throughput measurement")
    parser.add_argument("--repeats", type=positive_int, default=3, help="interleaved throughput rounds, best kept")
    parser.add_argument("--frames", type=positive_int, default=2_000, help="frames for the rendering rate")
    parser.add_argument("--fidelity", action="store_true", help="also measure backend fidelity and saturation")
    parser.add_argument("--soak-steps", type=non_negative_int, default=0, help="random steps of the soak (0: no soak)")
    parser.add_argument("--breakdown", action="store_true", help="also time each layer of a pymunk step")
    parser.add_argument("--seed", type=non_negative_int, default=0)
    args = parser.parse_args(argv)
    throughput(args.steps, args.seed, args.repeats)
    rendering(args.frames, args.seed)
    if args.breakdown:
        breakdown(args.steps, args.seed, args.repeats)
    if args.fidelity:
        fidelity()
        solver_budget(args.seed)
    if args.soak_steps:
        soak(args.soak_steps, args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
