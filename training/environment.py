"""Building the training and evaluation envs of a run."""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import gymnasium as gym

from mobman.envs.ids import make_env, resolve_env_id

if TYPE_CHECKING:  # SB3 (and torch) are imported where an env is built, not by the command lines' checks
    from stable_baselines3.common.vec_env import VecEnv

#: Modules imported before an env id is looked up (they register ids).
ENV_PACKAGES = ("mobman.envs",)

#: Offset added to the run's seed for the evaluation env, so it never replays training episodes.
EVAL_SEED_OFFSET = 1_000_000

#: ``--vec-env`` choices: envs in this process, one process per env, or one Gymnasium vector env.
VEC_ENVS = ("dummy", "subproc", "native")


def import_env_packages() -> None:
    """Import the packages that register env ids (here and in every worker process)."""
    for name in ENV_PACKAGES:
        importlib.import_module(name)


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


def _has_success(env: gym.Env | gym.vector.VectorEnv) -> bool:
    # The mobman envs report is_success on every step; other envs may not.
    return getattr(env.unwrapped, "__module__", "").startswith("mobman.")


def env_keywords(env_id: str) -> frozenset[str] | None:
    """The keyword arguments ``gym.make(env_id, ...)`` accepts: its own and the env's constructor's.

    ``None`` when the env's constructor takes any keyword (``**kwargs``) or its
    signature cannot be read; nothing is built.
    """
    from gymnasium.envs import registration

    spec = resolve_env_id(env_id)
    creator = spec.entry_point if callable(spec.entry_point) else registration.load_env_creator(str(spec.entry_point))
    try:
        parameters = inspect.signature(creator).parameters.values()
    except (TypeError, ValueError):
        return None
    keyword_kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    if any(parameter.kind is inspect.Parameter.VAR_KEYWORD for parameter in parameters):
        return None
    own = {parameter.name for parameter in parameters if parameter.kind in keyword_kinds}
    make = inspect.signature(registration.make).parameters.values()
    return frozenset((own | {parameter.name for parameter in make if parameter.kind in keyword_kinds}) - {"id"})


def check_env_kwarg_names(env_id: str, env_kwargs: Any, source: str) -> None:
    """Refuse env keyword arguments that are not a mapping or name a key the env does not accept.

    Raises
    ------
    ValueError
        Naming ``source`` (where the keyword arguments came from) and the first offending key.
    """
    if not isinstance(env_kwargs, Mapping):
        raise ValueError(f"{source} must be a mapping of the env's keyword arguments, got {env_kwargs!r}")
    accepted = env_keywords(env_id)
    for key in env_kwargs:
        if not isinstance(key, str):
            raise ValueError(f"{source}: env keyword {key!r} is not a string")
        if accepted is not None and key not in accepted:
            raise ValueError(
                f"{source}: {env_id!r} takes no keyword argument {key!r}; it takes {', '.join(sorted(accepted))}"
            )


def check_env_kwargs(env_id: str, env_kwargs: Mapping[str, Any]) -> tuple[gym.Space, gym.Space]:
    """Build one env with ``env_kwargs`` and reset it, so bad kwargs fail here with a clear message.

    Returns
    -------
    tuple
        The env's observation and action spaces (the env itself is closed).

    Raises
    ------
    ValueError
        If the env refuses the keyword arguments.
    """
    env = make_env(env_id, env_kwargs)  # its errors name the env and the keywords
    try:
        env.reset(seed=0)
        return env.observation_space, env.action_space
    except ValueError as error:
        raise ValueError(f"env {env_id!r} with {dict(env_kwargs)} cannot reset: {error}") from None
    finally:
        env.close()


def default_vec_env(env_id: str) -> str:
    """``"native"`` for an id registered with a ``vector_entry_point``, else ``"dummy"``."""
    return "native" if resolve_env_id(env_id).vector_entry_point is not None else "dummy"


def make_native_vec_env(env_id: str, n_envs: int, env_kwargs: Mapping[str, Any] | None = None) -> VecEnv:
    """One Gymnasium vector env of ``n_envs`` rows behind SB3's VecEnv API, monitored as :class:`EnvFactory`'s envs.

    The id's ``vector_entry_point`` where it has one, else Gymnasium's
    ``SyncVectorEnv``; both autoreset in the step that ends an episode (see
    :class:`mobman.training.vector.GymnasiumVecEnv`).
    """
    from gymnasium.vector import AutoresetMode

    from mobman.training.vector import GymnasiumVecEnv

    spec = resolve_env_id(env_id)
    kwargs = dict(env_kwargs or {})
    if spec.vector_entry_point is not None:
        vector = gym.make_vec(
            spec,
            num_envs=n_envs,
            vectorization_mode="vector_entry_point",
            autoreset_mode=AutoresetMode.SAME_STEP,
            **kwargs,
        )
    else:
        vector_kwargs = {"autoreset_mode": AutoresetMode.SAME_STEP}
        vector = gym.make_vec(spec, num_envs=n_envs, vectorization_mode="sync", vector_kwargs=vector_kwargs, **kwargs)
    envs = getattr(vector.unwrapped, "envs", None)
    success = _has_success(envs[0] if envs else vector)
    return GymnasiumVecEnv(vector, info_keywords=("is_success",) if success else ())


def make_vec_env(
    env_id: str,
    n_envs: int,
    env_kwargs: Mapping[str, Any] | None = None,
    seed: int | None = None,
    vec_env: str = "subproc",
) -> VecEnv:
    """A vectorised env of ``n_envs`` monitored copies.

    Parameters
    ----------
    vec_env:
        One of :data:`VEC_ENVS`: ``"subproc"`` uses
        :class:`~stable_baselines3.common.vec_env.SubprocVecEnv` when
        ``n_envs > 1`` (one process per env), else ``DummyVecEnv``;
        ``"dummy"`` always ``DummyVecEnv``; ``"native"`` one Gymnasium vector
        env (:func:`make_native_vec_env`).
    seed:
        Env ``i`` is seeded with ``seed + i`` at its first reset; ``None`` leaves the envs unseeded.
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    if vec_env not in VEC_ENVS:
        raise ValueError(f"vec_env must be one of {', '.join(map(repr, VEC_ENVS))}, got {vec_env!r}")
    factories: list[Callable[[], gym.Env]] = [EnvFactory(env_id, env_kwargs) for _ in range(n_envs)]
    if vec_env == "native":
        venv: VecEnv = make_native_vec_env(env_id, n_envs, env_kwargs)
    elif vec_env == "subproc" and n_envs > 1:
        venv = SubprocVecEnv(factories)
    else:
        venv = DummyVecEnv(factories)
    if seed is not None:
        venv.seed(seed)
        venv.action_space.seed(seed)
    return venv
