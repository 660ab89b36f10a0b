"""Actions sampled from a saved policy's Gaussian, reproducible per episode and the same in a batch.

A stochastic SB3 or SBX policy (PPO, SAC, TQC, CrossQ) acts with a
diagonal Gaussian: ``a = loc + scale * noise``, passed through ``tanh``
where the policy squashes, then clipped or rescaled to the action space
exactly as the policy's own ``predict`` does.  Here the ``noise`` comes from
one numpy generator per episode, seeded from the episode's first
observation (:func:`observation_seed`), instead of the framework's global
stream.  So

- an episode draws the same actions in any worker and in any order;
- a batch of episodes (``mobman-eval --batch-models``) draws, row by row,
  what each episode draws alone, and its actions differ from those of one
  episode at a time only by the batched forward pass's float32 rounding;
- the caller's torch stream and the model's JAX key are left alone.

:class:`EpisodeNoise` keeps the generators; a batch's ``state`` (one
integer per row, as SB3's ``predict`` returns a recurrent state) says which
episode a row plays, so the harness can cut a batch to its running rows.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from typing import Any

import numpy as np

from mobman.envs.observation import batch_rows

#: Fewest rows a JAX policy's batch is padded to, so a shrinking batch compiles a few sizes only.
PAD_ROWS = 8


def padded_rows(rows: int) -> int:
    """The next power of two at or above ``rows``, at least :data:`PAD_ROWS`."""
    return max(PAD_ROWS, 1 << (rows - 1).bit_length())


def pad_batch(batch: np.ndarray, rows: int) -> np.ndarray:
    """``batch`` with its last row repeated up to ``rows`` rows."""
    return np.concatenate([batch, np.repeat(batch[-1:], rows - len(batch), axis=0)])


def observation_seed(observation) -> int:
    """A 32-bit seed from an observation's float32 bytes (a dict's entries in key order)."""
    if isinstance(observation, Mapping):
        parts = [np.asarray(observation[key], dtype=np.float32).tobytes() for key in sorted(observation)]
    else:
        parts = [np.asarray(observation, dtype=np.float32).tobytes()]
    return zlib.crc32(b"".join(parts))


class EpisodeNoise:
    """Standard normal draws from one generator per episode, seeded from its first observation.

    :meth:`draw` takes a batch's ``state`` (the episode ids its rows play,
    as returned by the previous call) and its ``episode_start`` flags.  A row
    that starts an episode, or whose id is unknown, gets a new id and a
    generator seeded with :func:`observation_seed` of its observation.  With
    ``state=None`` rows are kept by their position, as in a VecEnv loop;
    with ``episode_start=None`` every call starts an episode.
    """

    def __init__(self) -> None:
        self._generators: dict[int, np.random.Generator] = {}
        self._next_id = 0
        self._by_position = np.zeros(0, dtype=np.int64)

    def draw(
        self, observation: Any, rows: int, dim: int, state: Any, episode_start: Any
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(noise, ids)``: a ``(rows, dim)`` float32 draw per row, and each row's episode id (the next ``state``)."""
        if state is None:
            ids = self._by_position if len(self._by_position) == rows else np.full(rows, -1, dtype=np.int64)
        else:
            ids = np.asarray(state)
            if ids.shape != (rows,) or not np.issubdtype(ids.dtype, np.integer):
                raise ValueError(
                    f"state of sampled actions must hold one integer episode id per row, {rows} rows; "
                    f"got {ids.dtype} of shape {ids.shape}"
                )
        if episode_start is None:
            starts = np.ones(rows, dtype=bool)
        else:
            starts = np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (rows,))
        ids = ids.astype(np.int64, copy=True)
        noise = np.empty((rows, dim), dtype=np.float32)
        for row in range(rows):
            generator = None if starts[row] else self._generators.get(int(ids[row]))
            if generator is None:
                self._generators.pop(int(ids[row]), None)
                ids[row] = self._next_id
                self._next_id += 1
                generator = np.random.default_rng(observation_seed(batch_rows(observation, row)))
                self._generators[int(ids[row])] = generator
            noise[row] = generator.standard_normal(dim, dtype=np.float32)
        if state is None:
            self._by_position = ids
        return noise, ids


def check_samplable(model: Any, source: str) -> None:
    """Refuse a model whose actions this module cannot draw: gSDE exploration, or not a Box action space."""
    from gymnasium import spaces

    if not isinstance(model.action_space, spaces.Box):
        raise ValueError(f"{source!r} acts in {model.action_space}: sampled actions need a Box action space")
    if getattr(model, "use_sde", False):
        raise ValueError(f"{source!r} explores with gSDE, whose noise is not drawn per action: sample its mode instead")


def sampled_actions(model: Any, observation: Any, noise: np.ndarray, framework: str) -> np.ndarray:
    """Actions of a batch: ``loc + scale * noise`` of the policy's Gaussian, squashed and bounded as ``predict`` does.

    ``observation`` is a batch as the model reads it (normalised, with any
    appended features); ``noise`` has one row per observation.
    """
    if framework == "jax":
        raw = _jax_draw(model.policy, observation, noise)
    else:
        raw = _torch_draw(model.policy, observation, noise)
    policy = model.policy
    actions = raw.reshape((-1, *policy.action_space.shape))
    if policy.squash_output:
        return policy.unscale_action(np.clip(actions, -1.0, 1.0))
    return np.clip(actions, policy.action_space.low, policy.action_space.high)


def _torch_draw(policy: Any, observation: Any, noise: np.ndarray) -> np.ndarray:
    import torch
    from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution

    policy.set_training_mode(False)
    tensor, _ = policy.obs_to_tensor(observation)
    with torch.no_grad():
        if hasattr(policy, "get_distribution"):  # on-policy: ActorCriticPolicy
            distribution = policy.get_distribution(tensor)
        else:  # SAC, TQC, CrossQ: the actor's squashed Gaussian
            mean, log_std, _ = policy.actor.get_action_dist_params(tensor)
            distribution = policy.actor.action_dist.proba_distribution(mean, log_std)
        gaussian = distribution.distribution
        raw = gaussian.loc + gaussian.scale * torch.as_tensor(noise, dtype=gaussian.loc.dtype)
        if isinstance(distribution, SquashedDiagGaussianDistribution):
            raw = torch.tanh(raw)
    return raw.cpu().numpy()


_JAX_DRAWS: dict[bool, Any] = {}


def _jax_draw(policy: Any, observation: Any, noise: np.ndarray) -> np.ndarray:
    observation, _ = policy.prepare_obs(observation)
    rows = len(noise)
    padded = padded_rows(rows)
    observation, noise = pad_batch(np.asarray(observation), padded), pad_batch(noise, padded)
    batch_stats = hasattr(policy.actor_state, "batch_stats")  # CrossQ's actor normalises its batches
    if batch_stats not in _JAX_DRAWS:
        _JAX_DRAWS[batch_stats] = _compile_jax_draw(batch_stats)
    return np.asarray(_JAX_DRAWS[batch_stats](policy.actor_state, observation, noise))[:rows]


def _compile_jax_draw(batch_stats: bool):
    import jax
    import jax.numpy as jnp
    from sbx.common.distributions import TanhTransformedDistribution

    def draw(actor_state, observation, noise):
        if batch_stats:
            variables = {"params": actor_state.params, "batch_stats": actor_state.batch_stats}
            distribution = actor_state.apply_fn(variables, observation, train=False)
        else:
            distribution = actor_state.apply_fn(actor_state.params, observation)
        squashed = isinstance(distribution, TanhTransformedDistribution)
        gaussian = distribution.distribution if squashed else distribution
        raw = gaussian.loc + gaussian.stddev() * noise
        return jnp.tanh(raw) if squashed else raw

    return jax.jit(draw)
