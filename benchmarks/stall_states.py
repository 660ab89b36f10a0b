"""Where a SAC-family run's deterministic policy stops short: its action and its distribution there.

Usage::

    python benchmarks/stall_states.py RUN_DIR [--episodes 60] [--seed 1000] [--env-kwargs backend=kinematic]

Plays ``--episodes`` episodes of the run's deterministic policy (the
distribution's mode, as the harness scores it) on ``mobman/Reach3R-v0``
from reset seeds ``--seed``, ``--seed + 1``, ...  For each episode that
ends without success it prints the final distance to the set-point, the
largest |action| over the last 20 steps, and at the final state the
policy's Gaussian before the tanh squashing: its mean ``mu`` (the mode is
``tanh(mu)``) and its standard deviation (the sampled actions' spread).
A mean of about zero on every channel with the arm at rest is a fixed point
of the deterministic closed loop that the sampled policy leaves by its
noise.  SBX (``--framework jax``) and SB3 torch runs of SAC and TQC are
read alike.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np

from mobman.envs.arguments import non_negative_int, parse_assignments, positive_int
from mobman.envs.ids import make_env
from mobman.training.runs import load_policy

ENV_ID = "mobman/Reach3R-v0"

#: Steps at the end of a failed episode over which the largest |action| is taken.
TAIL = 20


def gaussian(policy, observation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The policy's pre-squashing mean and standard deviation at one raw env observation."""
    normalized = policy.normalize_obs(observation)[None]
    if policy.framework == "jax":
        import jax.numpy as jnp

        sbx_policy = policy.model.policy
        distribution = sbx_policy.actor.apply(sbx_policy.actor_state.params, jnp.asarray(normalized)).distribution
        return np.asarray(distribution.loc)[0], np.asarray(distribution.stddev())[0]
    import torch

    actor = policy.model.policy.actor
    with torch.no_grad():
        mean, log_std, _ = actor.get_action_dist_params(torch.as_tensor(normalized, dtype=torch.float32))
    return mean.numpy()[0], log_std.exp().numpy()[0]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python benchmarks/stall_states.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", help="a mobman-train run directory of SAC or TQC")
    parser.add_argument("--episodes", type=positive_int, default=60, help="episodes (60)")
    parser.add_argument("--seed", type=non_negative_int, default=1000, help="first reset seed (1000)")
    parser.add_argument("--env-kwargs", nargs="+", default=["backend=kinematic"], metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    env = make_env(ENV_ID, parse_assignments(args.env_kwargs, "--env-kwargs"))
    policy = load_policy(args.run_dir, ENV_ID, env=env)
    if policy.algo not in ("sac", "tqc", "her"):
        parser.error(f"{args.run_dir} is a {policy.algo} run; the stall probe reads SAC and TQC policies")
    error_at = env.unwrapped.observation_layout["error"]
    failures, at_rest = 0, 0
    print(f"{'reset seed':>10} {'steps':>6} {'final error [m]':>16} {'max |a| last 20':>16}  mu / std before tanh")
    for episode in range(args.episodes):
        observation, _ = env.reset(seed=args.seed + episode)
        actions = []
        terminated = truncated = False
        while not (terminated or truncated):
            action, _ = policy.predict(observation)
            observation, _, terminated, truncated, _ = env.step(action)
            actions.append(np.abs(action).max())
        if terminated:
            continue
        failures += 1
        tail = max(actions[-TAIL:])
        at_rest += tail < 0.01
        mean, std = gaussian(policy, observation)
        error = float(np.linalg.norm(observation[error_at]))
        print(
            f"{args.seed + episode:>10} {len(actions):>6} {error:>16.3f} {tail:>16.3f}  "
            f"{np.array2string(mean, precision=3, suppress_small=True)} / {np.array2string(std, precision=3)}"
        )
    print(
        f"{failures} of {args.episodes} episodes failed; "
        f"{at_rest} of them at rest (max |a| < 0.01 over the last {TAIL} steps)"
    )
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
