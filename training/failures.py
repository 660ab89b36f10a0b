"""Where a trained off-policy agent fails on the harness's suite, and what its own critic says there.

Every start of the evaluation suite is played exactly as ``mobman-eval`` plays
it (same conditions, same deterministic ``predict``).  For each episode the
harness scores as a failure, the agent's critic ``Q(s, a)`` is probed at the
last observed state ``s``:

``action``
    ``max |a|`` of the deterministic action (normalised units); close to 0
    at a stall short of the set-point.
``sigma``
    SAC and TQC: the policy's noise scale (pre-squash standard deviation,
    mean over action channels), the noise the agent explored with.
``q_action`` / ``q_best`` / ``gain``
    ``Q`` of the deterministic action, the largest ``Q`` over ``samples``
    actions drawn uniformly from the action box (and the deterministic one),
    and their difference (>= 0).
``dq_da``
    ``||dQ/da||`` at the deterministic action.

A failure with a clear ``gain`` and ``dq_da`` means the critic already ranks
another action higher where the actor stopped: the actor has not followed its
critic there.  A ``gain`` near 0 means the critic sees no better action (the
value estimate is what is wrong).  ``Q`` is the value the algorithm's actor is
trained on: the minimum over SAC's critics, TD3's first critic, the mean over
TQC's quantiles.

Usage::

    python -m mobman.training.failures RUN_DIR [--episodes 200] [--seed 0]
                                       [--env-kwargs backend=kinematic] [--samples 4000] [--json PATH]

``--env-kwargs`` default to the kwargs the run was trained with.  Runs of
the ``jax`` framework (SBX) are refused: their critics are flax modules.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mobman.envs.arguments import non_negative_int, parse_assignments, positive_int
from mobman.training.runs import atomic_write_json, load_policy, read_run_info

PROG = "python -m mobman.training.failures"


class _LastObservation:
    """A policy wrapper that remembers the last observation it acted on."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        self.observation = None

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        self.observation = observation
        return self.policy.predict(observation, state=state, episode_start=episode_start, deterministic=deterministic)


def _critic_kind(model: Any) -> str:
    from sb3_contrib import TQC
    from stable_baselines3 import SAC, TD3

    if isinstance(model, TQC):
        return "tqc"
    if isinstance(model, SAC):
        return "sac"
    if isinstance(model, TD3):
        return "td3"
    raise ValueError(
        f"probing needs an agent with an action-value critic (SAC, TD3, TQC or HER), got {type(model).__name__}"
    )


def _repeat(observation, count: int):
    if isinstance(observation, dict):
        return {key: value.expand(count, *value.shape[1:]) for key, value in observation.items()}
    return observation.expand(count, *observation.shape[1:])


def critic_value(model: Any, observation, actions):
    """``Q(s, a)`` as the algorithm's actor is trained on it, shape ``(len(actions),)``.

    ``observation`` is a batch of one (a tensor or a dict of tensors, as
    ``policy.obs_to_tensor`` returns it); ``actions`` are squashed actions in
    ``[-1, 1]``, shape ``(k, action_dim)``.
    """
    import torch

    kind = _critic_kind(model)
    batch = _repeat(observation, actions.shape[0])
    if kind == "tqc":
        return model.critic(batch, actions).mean(dim=(1, 2))
    if kind == "td3":
        return model.critic.q1_forward(batch, actions)[:, 0]
    return torch.min(torch.cat(model.critic(batch, actions), dim=1), dim=1).values


def probe(model: Any, observation, samples: int, generator) -> dict[str, float]:
    """Critic figures at one normalised observation (see the module docstring)."""
    import torch

    kind = _critic_kind(model)
    obs_tensor, _ = model.policy.obs_to_tensor(observation)
    with torch.no_grad():
        if kind == "td3":
            action = model.actor(obs_tensor)
            sigma = math.nan
        else:
            mean, log_std, _ = model.actor.get_action_dist_params(obs_tensor)
            action = torch.tanh(mean)
            sigma = float(log_std.exp().mean())
        drawn = torch.rand(samples, action.shape[1], generator=generator) * 2.0 - 1.0
        values = critic_value(model, obs_tensor, torch.cat([action, drawn]))
    at_action = action.clone().requires_grad_(True)
    (gradient,) = torch.autograd.grad(critic_value(model, obs_tensor, at_action).sum(), at_action)
    q_action, q_best = float(values[0]), float(values.max())
    return {
        "action": float(action.abs().max()),
        "sigma": sigma,
        "q_action": q_action,
        "q_best": q_best,
        "gain": q_best - q_action,
        "dq_da": float(gradient.norm()),
    }


def failures(
    run_dir: str | Path,
    episodes: int = 200,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    samples: int = 4000,
) -> dict[str, Any]:
    """Play the suite, probe the critic at every failure; returns ``{"episodes", "failures": [rows]}``.

    Each row holds ``episode`` (suite index), ``final_error`` [m] and the
    figures of :func:`probe`.  ``env_kwargs=None`` uses the run's own.
    """
    import torch

    from mobman.envs.ids import make_env
    from mobman.eval.metrics import MetricContext, episode_metrics
    from mobman.eval.runner import run_episode
    from mobman.eval.suite import generate_suite

    info = read_run_info(run_dir)
    framework = str(info.get("framework") or "torch")
    if framework != "torch":
        raise ValueError(
            f"run {str(run_dir)!r} was trained with framework {framework!r}: the failure probe reads SB3's torch "
            "critics (and their gradients), which a jax (SBX) run does not have; train with --framework torch to "
            "probe it"
        )
    env_id = info["env_id"]
    kwargs = dict(info.get("env_kwargs") or {}) if env_kwargs is None else dict(env_kwargs)
    policy = load_policy(run_dir, env_id)
    _critic_kind(policy.model)  # refuse PPO before playing anything
    env = make_env(env_id, kwargs)
    context = MetricContext.from_env(env)
    recorder = _LastObservation(policy)
    generator = torch.Generator().manual_seed(seed)
    rows = []
    try:
        for condition in generate_suite(env_id, episodes, seed, kwargs).conditions:
            record = run_episode(env, recorder, condition)
            metrics = episode_metrics(record, context)
            if metrics["success"]:
                continue
            figures = probe(policy.model, policy.normalize_obs(recorder.observation), samples, generator)
            rows.append({"episode": condition.index, "final_error": metrics["final_error"], **figures})
    finally:
        env.close()
    return {"run": str(run_dir), "env_id": env_id, "env_kwargs": kwargs, "episodes": episodes, "failures": rows}


def _median(rows: Sequence[dict], key: str) -> float:
    values = [row[key] for row in rows if not math.isnan(row[key])]
    return float(np.median(values)) if values else math.nan


def format_report(result: Mapping[str, Any]) -> str:
    rows = result["failures"]
    lines = [
        f"{result['run']}: {len(rows)} of {result['episodes']} episodes fail on {result['env_id']} "
        f"{result['env_kwargs'] or ''}".rstrip(),
        f"{'episode':>7} {'final error m':>13} {'max |a|':>9} {'sigma':>6} {'Q(a)':>8} {'Q best':>8} "
        f"{'gain':>7} {'|dQ/da|':>8}",
    ]
    for row in rows:
        lines.append(
            f"{row['episode']:>7} {row['final_error']:>13.3f} {row['action']:>9.1e} {row['sigma']:>6.3f} "
            f"{row['q_action']:>8.3f} {row['q_best']:>8.3f} {row['gain']:>7.3f} {row['dq_da']:>8.3f}"
        )
    if rows:
        keys = ("final_error", "action", "sigma", "gain", "dq_da")
        lines.append("median  " + "  ".join(f"{key} {_median(rows, key):.3g}" for key in keys))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", help="a mobman-train run directory (SAC, TD3, TQC or HER)")
    parser.add_argument("--episodes", type=positive_int, default=200, help="suite size, as mobman-eval (200)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="suite seed, as mobman-eval (0)")
    parser.add_argument("--env-kwargs", nargs="+", metavar="KEY=VALUE", help="default: the run's own")
    parser.add_argument("--samples", type=positive_int, default=4000, help="actions drawn per failure (4000)")
    parser.add_argument("--json", type=Path, help="also write the rows to this JSON file (atomically)")
    args = parser.parse_args(argv)
    try:
        kwargs = parse_assignments(args.env_kwargs, "--env-kwargs") if args.env_kwargs else None
        result = failures(args.run_dir, args.episodes, args.seed, kwargs, args.samples)
    except ValueError as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    print(format_report(result))
    if args.json is not None:
        atomic_write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
