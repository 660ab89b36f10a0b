"""A run's inputs resolved once into a typed, frozen :class:`TrainingPlan`.

A new run's :class:`RunSettings` (the command line, or a caller's own) and
its hyper-parameter file become a plan in :func:`plan_run`; an existing
run's ``run.json`` and ``config.yml`` become one in :func:`plan_of_run`.
Either way every value is checked and converted here, at the boundary: the
hyper-parameters are resolved into SB3 arguments once, and the env is built
at most once (a new run's env, to check its keyword arguments and read its
spaces; a resumed run's spaces come from ``run.json``).  The experiment
manager (:mod:`mobman.training.experiment`) only reads the plan.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from mobman.envs.ids import make_env, resolve_env_id
from mobman.envs.robot import check_integer
from mobman.training import runs
from mobman.training.algorithms import DEFAULT_FRAMEWORK, Algorithm, check_framework, get_algorithm, jax_settings
from mobman.training.environment import VEC_ENVS, check_env_kwarg_names, check_env_kwargs, default_vec_env
from mobman.training.hyperparams import (
    LITERAL_KEYS,
    NOISE_TYPES,
    SCHEDULE_KEYS,
    default_hyperparams_path,
    load_hyperparams,
    normalize_kwargs,
    parse_literal,
    parse_schedule,
    to_int,
)
from mobman.training.lagrangian import check_settings as check_lagrangian

#: HER settings used by ``--algo her`` when the YAML entry names none.
DEFAULT_HER_KWARGS = {"goal_selection_strategy": "future", "n_sampled_goal": 4}

#: The hyper-parameter entry's key for the env's keyword arguments (rl-zoo3's name).
ENV_KWARGS_KEY = "env_kwargs"


@dataclass(frozen=True)
class LagrangianSettings:
    """Options of :class:`~mobman.training.lagrangian.LagrangianPenalty` (see there)."""

    budget: float | dict[str, float]
    multiplier_lr: float = 0.05
    initial_multiplier: float = 0.0
    max_multiplier: float = 100.0
    update_interval: int = 2048


@dataclass
class RunSettings:
    """What a caller asks of a new run besides the hyper-parameter file; :func:`plan_run` resolves it.

    Attributes
    ----------
    algo, env_id:
        ``--algo`` name and env id.
    framework:
        ``"torch"`` (SB3, the default) or ``"jax"`` (SBX); see :mod:`mobman.training.algorithms`.
    run_dir:
        The run directory to create (it must not exist or be empty).
    timesteps:
        Training steps; ``None`` takes ``n_timesteps`` from the YAML entry.
    seed:
        Seeds SB3, the training envs (``seed + i``) and the evaluation env.
    n_envs:
        Parallel training envs; ``None`` takes ``n_envs`` from the entry.
    env_kwargs:
        Keyword arguments of ``gym.make`` (reward penalties, backend, ...),
        as ``--env-kwargs`` gives them.  They are merged over the entry's
        own ``env_kwargs`` (rl-zoo3's key): where both name a key, this one
        wins.
    hyperparams:
        Overrides of the YAML entry (YAML-level values, e.g. ``lin_3e-4``).
    hyperparams_file:
        A YAML file instead of the packaged one.
    eval_freq, eval_episodes:
        Periodic evaluation every ``eval_freq`` steps (0: none) over ``eval_episodes`` episodes.
    save_freq:
        Steps between checkpoints (0: only at the end).
    lagrangian:
        Adapt a cost penalty toward a budget (``None``: off).
    vec_env:
        ``"dummy"`` (every env in this process, SB3's and rl-zoo3's default),
        ``"subproc"`` (one process per env, for envs that cost more than
        the inter-process round trip or machines with many cores; on few
        cores ``"dummy"`` is faster for these envs, see ``python
        benchmarks/training_speed.py``) or ``"native"`` (one Gymnasium vector
        env, the id's ``vector_entry_point`` where it has one, see
        :mod:`mobman.training.vector`); the algorithm is the same either way.
        ``None`` takes ``"native"`` for an id with a ``vector_entry_point``,
        else ``"dummy"``.  The evaluation env is a ``DummyVecEnv`` always.
    """

    algo: str
    env_id: str
    run_dir: Path
    timesteps: int | None = None
    seed: int = 0
    n_envs: int | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    hyperparams: dict[str, Any] = field(default_factory=dict)
    hyperparams_file: str | None = None
    eval_freq: int = 25_000
    eval_episodes: int = 10
    save_freq: int = 10_000
    lagrangian: LagrangianSettings | None = None
    vec_env: str | None = None
    framework: str = DEFAULT_FRAMEWORK


# ------------------------------------------------------------------ hyper-parameters
@dataclass(frozen=True)
class Resolved:
    """Hyper-parameters turned into what SB3 takes.

    Attributes
    ----------
    config:
        The YAML-level entry they were resolved from (what ``config.yml`` stores).
    policy:
        The policy name or class.
    n_envs, n_timesteps:
        Parallel training envs and the total number of steps.
    normalize:
        ``VecNormalize`` keyword arguments, or ``None`` without normalisation.
    model_kwargs:
        The algorithm's constructor arguments (``action_noise`` still as ``(type, std)``).
    """

    config: dict[str, Any]
    policy: Any
    n_envs: int
    n_timesteps: int
    normalize: dict[str, Any] | None
    model_kwargs: dict[str, Any]


def resolve_hyperparams(
    algorithm: Algorithm,
    config: Mapping[str, Any],
    env_id: str,
    env_kwargs: Mapping[str, Any] | None = None,
    goal_conditioned: bool | None = None,
) -> Resolved:
    """Turn a YAML-level entry (already checked for unknown keys) into SB3 arguments.

    The entry's ``env_kwargs`` are the env's, not the algorithm's: they are
    left out of the SB3 arguments (the plan merges them into the env's).

    Parameters
    ----------
    goal_conditioned:
        Whether the env's observations are a ``Dict`` with ``desired_goal``;
        ``None`` builds one env (with ``env_kwargs``) to find out.

    Raises
    ------
    ValueError
        On a value that cannot be used (bad schedule, literal, noise type, missing ``n_timesteps``, ...).
    """
    from stable_baselines3 import HerReplayBuffer

    entry = dict(config)
    entry.pop(ENV_KWARGS_KEY, None)
    if "n_timesteps" not in entry:
        raise ValueError(f"no timestep count: give --timesteps or n_timesteps in the entry for {env_id!r}")
    n_timesteps = to_int(entry.pop("n_timesteps"), "n_timesteps")
    n_envs = to_int(entry.pop("n_envs", 1), "n_envs")
    if goal_conditioned is None:
        goal_conditioned = is_goal_conditioned(env_id, env_kwargs)
    policy = entry.pop("policy", "MultiInputPolicy" if goal_conditioned else "MlpPolicy")
    normalize = normalize_kwargs(entry.pop("normalize", False), entry.get("gamma"))
    for key in SCHEDULE_KEYS:
        if key in entry:
            entry[key] = parse_schedule(entry[key], key)
    for key in LITERAL_KEYS:
        if key in entry and isinstance(entry[key], str):
            entry[key] = parse_literal(entry[key], key, algorithm.framework)
    if "train_freq" in entry and isinstance(entry["train_freq"], list):
        entry["train_freq"] = tuple(entry["train_freq"])
    noise_type = entry.pop("noise_type", None)
    noise_std = entry.pop("noise_std", None)
    if algorithm.her:
        entry.setdefault("replay_buffer_class", HerReplayBuffer)
        entry.setdefault("replay_buffer_kwargs", dict(DEFAULT_HER_KWARGS))
        if entry["replay_buffer_class"] is not HerReplayBuffer:
            raise ValueError(f"--algo her trains with HerReplayBuffer, the entry sets {entry['replay_buffer_class']}")
    if entry.get("replay_buffer_class") is HerReplayBuffer and not goal_conditioned:
        raise ValueError(f"HER needs a goal-conditioned env (Dict observations), {env_id!r} is not one")
    if goal_conditioned and policy != "MultiInputPolicy":
        raise ValueError(f"{env_id!r} has Dict observations: policy must be 'MultiInputPolicy', got {policy!r}")
    if noise_type is not None:
        if noise_type not in NOISE_TYPES:
            raise ValueError(f"noise_type must be one of {NOISE_TYPES}, got {noise_type!r}")
        if not (isinstance(noise_std, (int, float)) and math.isfinite(noise_std) and noise_std >= 0):
            raise ValueError(f"noise_std must be a number >= 0 with noise_type, got {noise_std!r}")
        entry["action_noise"] = (noise_type, float(noise_std))
    return Resolved(dict(config), policy, n_envs, n_timesteps, normalize, entry)


def summary_is_goal_conditioned(summary: Mapping[str, Any]) -> bool:
    """Whether a :func:`~mobman.training.runs.space_summary` is a ``Dict`` with ``desired_goal`` (what HER needs)."""
    return summary.get("type") == "Dict" and "desired_goal" in dict(summary.get("spaces") or {})


def is_goal_conditioned(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> bool:
    """Whether the env's observations are a ``Dict`` with ``desired_goal``; builds one env to see."""
    env = make_env(env_id, env_kwargs)
    try:
        return summary_is_goal_conditioned(runs.space_summary(env.observation_space))
    finally:
        env.close()


# ------------------------------------------------------------------ the plan
def run_framework(info: Mapping[str, Any]) -> str:
    """The framework a run was trained with (runs from before frameworks existed are ``torch``)."""
    return str(info.get("framework") or DEFAULT_FRAMEWORK)


#: ``run.json`` keys that, with ``config.yml``, define a run: a failed run is taken up again only if they agree.
IDENTITY_KEYS = (
    "framework",
    "algo",
    "env_id",
    "env_kwargs",
    "seed",
    "n_timesteps",
    "n_envs",
    "vec_env",
    "eval_freq",
    "eval_episodes",
    "save_freq",
    "lagrangian",
    "hyperparams_file",
)


@dataclass(frozen=True)
class TrainingPlan:
    """Everything that defines a run, checked and resolved once; the experiment reads nothing else.

    Build one with :func:`plan_run` (a new run) or :func:`plan_of_run` (an
    existing one); :meth:`record` is its part of ``run.json``.

    Attributes
    ----------
    algorithm:
        The algorithm and its framework.
    env_id, env_kwargs:
        The env and its keyword arguments (the hyper-parameter entry's
        ``env_kwargs`` merged under the caller's), read-only.
    seed:
        Seeds SB3, the training envs (``seed + i``) and the evaluation env.
    vec_env:
        One of :data:`~mobman.training.environment.VEC_ENVS`.
    eval_freq, eval_episodes, save_freq:
        As :class:`RunSettings` has them.
    lagrangian:
        The cost penalty's settings, or ``None``.
    hyperparams_file:
        The name of the hyper-parameter file given instead of the packaged one, or ``None``.
    hyperparams:
        The resolved hyper-parameters (SB3 arguments) and the YAML-level entry they came from.
    observation_space, action_space:
        Plain-JSON summaries of the env's spaces (:func:`~mobman.training.runs.space_summary`);
        ``None`` for runs written before ``run.json`` stored them.
    jax_settings:
        The JAX environment variables a ``jax`` run was created with, else ``None``.
    """

    algorithm: Algorithm
    env_id: str
    env_kwargs: Mapping[str, Any]
    seed: int
    vec_env: str
    eval_freq: int
    eval_episodes: int
    save_freq: int
    lagrangian: LagrangianSettings | None
    hyperparams_file: str | None
    hyperparams: Resolved
    observation_space: Mapping[str, Any] | None
    action_space: Mapping[str, Any] | None
    jax_settings: Mapping[str, str | None] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "env_kwargs", MappingProxyType(dict(self.env_kwargs)))

    @property
    def n_timesteps(self) -> int:
        """Training steps in all."""
        return self.hyperparams.n_timesteps

    @property
    def n_envs(self) -> int:
        """Parallel training envs."""
        return self.hyperparams.n_envs

    @property
    def config(self) -> dict[str, Any]:
        """The YAML-level hyper-parameters (what ``config.yml`` stores)."""
        return self.hyperparams.config

    def with_timesteps(self, total: int) -> TrainingPlan:
        """The same plan trained to ``total`` steps (``--resume --timesteps``)."""
        config = {**self.config, "n_timesteps": int(total)}
        hyperparams = dataclasses.replace(self.hyperparams, config=config, n_timesteps=int(total))
        return dataclasses.replace(self, hyperparams=hyperparams)

    def record(self) -> dict[str, Any]:
        """The plan as ``run.json`` stores it (plain JSON), without the run's status."""
        record: dict[str, Any] = {
            "format": runs.RUN_FORMAT,
            "format_version": runs.RUN_FORMAT_VERSION,
            "framework": self.algorithm.framework,
            "algo": self.algorithm.name,
            "env_id": self.env_id,
            "env_kwargs": dict(self.env_kwargs),
            "seed": self.seed,
            "n_timesteps": self.n_timesteps,
            "n_envs": self.n_envs,
            "vec_env": self.vec_env,
            "eval_freq": self.eval_freq,
            "eval_episodes": self.eval_episodes,
            "save_freq": self.save_freq,
            "lagrangian": asdict(self.lagrangian) if self.lagrangian is not None else None,
            "hyperparams_file": self.hyperparams_file,
            "observation_space": _plain(self.observation_space),
            "action_space": _plain(self.action_space),
        }
        if self.jax_settings is not None:
            record["jax_settings"] = dict(self.jax_settings)
        return record


def _plain(summary: Mapping[str, Any] | None) -> dict[str, Any] | None:
    return None if summary is None else dict(summary)


def merged_env_kwargs(
    env_id: str, entry: Mapping[str, Any], given: Mapping[str, Any], entry_source: str
) -> dict[str, Any]:
    """The env's keyword arguments: the entry's ``env_kwargs`` with ``given`` (``--env-kwargs``) over them.

    Raises
    ------
    ValueError
        If the entry's ``env_kwargs`` is not a mapping, or either names a key
        the env does not accept (naming the key and ``entry_source`` or
        ``--env-kwargs``).
    """
    from_entry = entry.get(ENV_KWARGS_KEY, {})
    check_env_kwarg_names(env_id, from_entry, f"{entry_source}: {ENV_KWARGS_KEY}")
    check_env_kwarg_names(env_id, given, "--env-kwargs")
    return {**dict(from_entry), **dict(given)}


def plan_run(settings: RunSettings) -> TrainingPlan:
    """Check every input of a new run and resolve it, with its hyper-parameter file, into a plan.

    Checked: the algorithm (and that its framework is installed), the env id,
    the counts, the hyper-parameter keys and their values' types and ranges,
    the env's keyword arguments (one env is built with them and reset), and
    the Lagrangian settings.  The output directory is not looked at.

    Raises
    ------
    ValueError
        On an unknown algorithm, env id, hyper-parameter key or env keyword, or a bad value.
    """
    algorithm = get_algorithm(settings.algo, check_framework(settings.framework))
    algorithm.cls  # noqa: B018 - refuse a framework that is not installed before anything else
    resolve_env_id(settings.env_id)
    if settings.timesteps is not None:
        check_integer("timesteps", settings.timesteps, 1)
    if settings.n_envs is not None:
        check_integer("n_envs", settings.n_envs, 1)
    seed = check_integer("seed", settings.seed, 0)
    eval_freq = check_integer("eval_freq", settings.eval_freq, 0)
    eval_episodes = check_integer("eval_episodes", settings.eval_episodes, 1)
    save_freq = check_integer("save_freq", settings.save_freq, 0)
    vec_env = default_vec_env(settings.env_id) if settings.vec_env is None else settings.vec_env
    if vec_env not in VEC_ENVS:
        raise ValueError(f"vec_env must be one of {', '.join(map(repr, VEC_ENVS))}, got {vec_env!r}")
    config = load_hyperparams(algorithm, settings.env_id, settings.hyperparams, settings.hyperparams_file)
    if settings.timesteps is not None:
        config["n_timesteps"] = int(settings.timesteps)
    if settings.n_envs is not None:
        config["n_envs"] = int(settings.n_envs)
    config = {key: config[key] for key in sorted(config)}
    if ENV_KWARGS_KEY in settings.hyperparams:
        entry_source = "--hyperparams"
    else:
        file = Path(settings.hyperparams_file) if settings.hyperparams_file else default_hyperparams_path(algorithm)
        entry_source = f"{file.name}[{settings.env_id}]"
    env_kwargs = merged_env_kwargs(settings.env_id, config, settings.env_kwargs, entry_source)
    observation_space, action_space = check_env_kwargs(settings.env_id, env_kwargs)
    observation_summary = runs.space_summary(observation_space)
    goal_conditioned = summary_is_goal_conditioned(observation_summary)
    hyperparams = resolve_hyperparams(algorithm, config, settings.env_id, env_kwargs, goal_conditioned=goal_conditioned)
    if settings.lagrangian is not None:
        from stable_baselines3 import HerReplayBuffer

        if hyperparams.model_kwargs.get("replay_buffer_class") is HerReplayBuffer:
            raise ValueError("the Lagrangian penalty cannot be combined with HER (HER recomputes rewards)")
        check_lagrangian(**asdict(settings.lagrangian))
    return TrainingPlan(
        algorithm=algorithm,
        env_id=settings.env_id,
        env_kwargs=env_kwargs,
        seed=seed,
        vec_env=vec_env,
        eval_freq=eval_freq,
        eval_episodes=eval_episodes,
        save_freq=save_freq,
        lagrangian=settings.lagrangian,
        hyperparams_file=Path(settings.hyperparams_file).name if settings.hyperparams_file else None,
        hyperparams=hyperparams,
        observation_space=observation_summary,
        action_space=runs.space_summary(action_space),
        jax_settings=jax_settings() if algorithm.framework == "jax" else None,
    )


def plan_of_run(info: Mapping[str, Any], config: Mapping[str, Any]) -> TrainingPlan:
    """The plan of an existing run from its ``run.json`` (``info``) and ``config.yml`` (``config``).

    No env is built for a run that stored its spaces (format version 2); an
    older run's env is built once to see whether it is goal-conditioned.

    Raises
    ------
    ValueError
        If the run's framework is not installed, or a stored value cannot be used.
    """
    algorithm = get_algorithm(str(info["algo"]), check_framework(run_framework(info)))
    algorithm.cls  # noqa: B018 - a missing framework is refused here, before the run is touched
    env_id = str(info["env_id"])
    env_kwargs = dict(info.get("env_kwargs") or {})
    observation_summary = info.get("observation_space")
    goal_conditioned = None if observation_summary is None else summary_is_goal_conditioned(observation_summary)
    hyperparams = resolve_hyperparams(algorithm, config, env_id, env_kwargs, goal_conditioned=goal_conditioned)
    lagrangian = info.get("lagrangian")
    stored_jax_settings = info.get("jax_settings")
    return TrainingPlan(
        algorithm=algorithm,
        env_id=env_id,
        env_kwargs=env_kwargs,
        seed=check_integer("seed", info["seed"], 0),
        vec_env=str(info["vec_env"]),
        eval_freq=check_integer("eval_freq", info["eval_freq"], 0),
        eval_episodes=check_integer("eval_episodes", info["eval_episodes"], 1),
        save_freq=check_integer("save_freq", info["save_freq"], 0),
        lagrangian=LagrangianSettings(**lagrangian) if lagrangian else None,
        hyperparams_file=info.get("hyperparams_file"),
        hyperparams=hyperparams,
        observation_space=observation_summary,
        action_space=info.get("action_space"),
        jax_settings=dict(stored_jax_settings) if isinstance(stored_jax_settings, Mapping) else None,
    )
