"""Building the training and evaluation envs of a run."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import gymnasium as gym

if TYPE_CHECKING:  # SB3 (and torch) are imported where an env is built, not by the command lines' checks
    from stable_baselines3.common.vec_env import VecEnv

#: Modules imported before an env id is looked up (they register ids).
ENV_PACKAGES = ("mobman.envs",)

#: Offset added to the run's seed for the evaluation env, so it never replays training episodes.
EVAL_SEED_OFFSET = 1_000_000


def import_env_packages() -> None:
    """Import the packages that register env ids (here and in every worker process)."""
    for name in ENV_PACKAGES:
        importlib.import_module(name)


def check_env_id(env_id: str) -> gym.envs.registration.EnvSpec:
    """The spec of a registered env id, or of a user's own ``module:id`` (its module imported first).

    Raises
    ------
    ValueError
        If the module of a ``module:id`` cannot be imported, or the id is not
        registered (the message lists the mobman ids); see
        :func:`mobman.envs.ids.resolve_env_id`.
    """
    from mobman.envs.ids import resolve_env_id

    import_env_packages()
    return resolve_env_id(env_id)


class EnvFactory:
    """A picklable ``() -> gym.Env`` for one worker of a vectorised env.

    Parameters
    ----------
    env_id:
        A registered id.
    env_kwargs:
        Passed to ``gym.make``.
    """

    def __init__(self, env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> None:
        self.env_id = env_id
        self.env_kwargs = dict(env_kwargs or {})

    def __call__(self) -> gym.Env:
        from stable_baselines3.common.monitor import Monitor

        import_env_packages()
        env = gym.make(self.env_id, **self.env_kwargs)
        return Monitor(env, info_keywords=("is_success",) if _has_success(env) else ())


def _has_success(env: gym.Env) -> bool:
    # The mobman envs report is_success on every step; other envs may not.
    return getattr(env.unwrapped, "__module__", "").startswith("mobman.")


def check_env_kwargs(env_id: str, env_kwargs: Mapping[str, Any]) -> None:
    """Build one env with ``env_kwargs`` and reset it, so bad kwargs fail here with a clear message.

    Raises
    ------
    ValueError
        If the env refuses the keyword arguments.
    """
    check_env_id(env_id)
    try:
        env = gym.make(env_id, **dict(env_kwargs))
    except TypeError as error:
        raise ValueError(f"env {env_id!r} refuses --env-kwargs {dict(env_kwargs)}: {error}") from None
    except ValueError as error:
        raise ValueError(f"env {env_id!r}: {error}") from None
    try:
        env.reset(seed=0)
    except ValueError as error:
        raise ValueError(f"env {env_id!r} with {dict(env_kwargs)} cannot reset: {error}") from None
    finally:
        env.close()


def make_vec_env(
    env_id: str,
    n_envs: int,
    env_kwargs: Mapping[str, Any] | None = None,
    seed: int | None = None,
    subprocess: bool = True,
) -> VecEnv:
    """A vectorised env of ``n_envs`` monitored copies.

    Parameters
    ----------
    subprocess:
        Use :class:`~stable_baselines3.common.vec_env.SubprocVecEnv` when
        ``n_envs > 1`` (one process per env), else ``DummyVecEnv``.
    seed:
        Env ``i`` is seeded with ``seed + i`` at its first reset; ``None`` leaves the envs unseeded.
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    factories = [EnvFactory(env_id, env_kwargs) for _ in range(n_envs)]
    if subprocess and n_envs > 1:
        venv: VecEnv = SubprocVecEnv(factories)
    else:
        venv = DummyVecEnv(factories)
    if seed is not None:
        venv.seed(seed)
        venv.action_space.seed(seed)
    return venv
