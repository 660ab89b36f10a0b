"""The algorithms ``mobman-train`` knows, per framework, and the hyper-parameter keys each accepts.

Two frameworks train the same algorithms through the same run machinery:
``torch`` (Stable-Baselines3 and sb3-contrib, the default) and ``jax``
(`SBX <https://github.com/araffin/sbx>`_, ``sbx-rl``, whose classes are SB3
algorithms with JAX networks: the same replay buffers, VecEnvs, callbacks and
logger).  JAX is imported only when a ``jax`` algorithm's class is first
needed, after :data:`JAX_ENVIRONMENT` has been applied.
"""

from __future__ import annotations

import importlib
import inspect
import os
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # SB3 (and torch) are imported on first use: ``mobman-train --help`` answers at once
    from stable_baselines3.common.base_class import BaseAlgorithm

#: Frameworks an algorithm can be trained with; the first is the default.
FRAMEWORKS = ("torch", "jax")
DEFAULT_FRAMEWORK = FRAMEWORKS[0]

#: How to install what ``--framework jax`` needs.
JAX_INSTALL = 'pip install "mobman[jax]"'

#: Environment variables set before JAX is first imported, where the user has not set them: XLA on the CPU,
#: each operation on one thread, so that a run takes one core and ``compare --parallel N`` runs side by side
#: (measure a setting with ``python benchmarks/training_speed.py --frameworks jax``).
JAX_ENVIRONMENT = {
    "JAX_PLATFORMS": "cpu",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}


class MissingFrameworkError(ValueError):
    """The packages of a framework are not installed (the message says how to install them)."""


def jax_settings() -> dict[str, str | None]:
    """The :data:`JAX_ENVIRONMENT` variables as this process has them (recorded in a JAX run's ``run.json``)."""
    return {name: os.environ.get(name) for name in JAX_ENVIRONMENT}


def _prepare_jax() -> None:
    """Apply :data:`JAX_ENVIRONMENT` where unset; it only takes effect if JAX is not imported yet."""
    if "jax" in sys.modules:
        return
    for name, value in JAX_ENVIRONMENT.items():
        os.environ.setdefault(name, value)


#: Keys of an rl-zoo3 hyper-parameter entry that are not constructor arguments.
ZOO_KEYS = frozenset({"n_timesteps", "policy", "n_envs", "normalize", "noise_type", "noise_std", "env_kwargs"})

#: rl-zoo3 keys that ``mobman-train`` refuses rather than silently ignores.
UNSUPPORTED_ZOO_KEYS = frozenset(
    {"env_wrapper", "vec_env_wrapper", "frame_stack", "callback", "monitor_kwargs", "post_process"}
)

#: Constructor arguments set by the experiment itself, never by a hyper-parameter file.
_RESERVED = frozenset(
    {"self", "env", "policy", "tensorboard_log", "verbose", "seed", "device", "_init_setup_model", "action_noise"}
)


@dataclass(frozen=True)
class Algorithm:
    """One entry of :data:`ALGORITHMS`.

    Attributes
    ----------
    name:
        The ``--algo`` name, which is also the stem of its YAML file.
    class_path:
        ``"module:Class"`` of the SB3, sb3-contrib or SBX class, imported on first use
        (sb3-contrib and SBX take seconds to import).
    hyperparams_file:
        Stem of the YAML file in ``mobman/training/hyperparams`` (``hyperparams/jax`` for the ``jax`` framework).
    her:
        Train with :class:`~stable_baselines3.HerReplayBuffer` (goal-conditioned envs only).
    stochastic_policy:
        Whether the trained policy is a distribution that actions can be sampled
        from (TD3's actor is deterministic: its exploration noise is not part of it).
    """

    name: str
    class_path: str
    hyperparams_file: str
    her: bool = False
    stochastic_policy: bool = True
    framework: str = DEFAULT_FRAMEWORK

    @property
    def cls(self) -> type[BaseAlgorithm]:
        """The algorithm class.

        Raises
        ------
        MissingFrameworkError
            If the framework's packages cannot be imported (for ``jax``: naming :data:`JAX_INSTALL`).
        """
        module, _, name = self.class_path.partition(":")
        if self.framework != "jax":
            return getattr(importlib.import_module(module), name)
        _prepare_jax()
        try:
            return getattr(importlib.import_module(module), name)
        except ImportError as error:
            raise MissingFrameworkError(
                f"--framework jax needs the jax extra (sbx-rl with jax and flax), which is not installed "
                f"({error}); install it with: {JAX_INSTALL}"
            ) from None

    @property
    def off_policy(self) -> bool:
        from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

        return issubclass(self.cls, OffPolicyAlgorithm)

    def constructor_keys(self) -> frozenset[str]:
        """Keyword arguments of the class constructor a hyper-parameter file may set."""
        keys: set[str] = set()
        for klass in self.cls.__mro__:
            if klass is object or "__init__" not in vars(klass):
                continue
            constructor = vars(klass)["__init__"]
            for name, parameter in inspect.signature(constructor).parameters.items():
                if parameter.kind in (parameter.POSITIONAL_OR_KEYWORD, parameter.KEYWORD_ONLY):
                    keys.add(name)
            # Stop at the first constructor without **kwargs: it defines what is accepted.
            if not any(p.kind is p.VAR_KEYWORD for p in inspect.signature(constructor).parameters.values()):
                break
        return frozenset(keys - _RESERVED)

    def allowed_keys(self) -> frozenset[str]:
        """Every key an entry of this algorithm's YAML file may hold."""
        keys = set(self.constructor_keys()) | ZOO_KEYS
        if not self.off_policy:
            keys -= {"noise_type", "noise_std"}
        return frozenset(keys)


#: The ``torch`` framework's algorithms (SB3 and sb3-contrib).
ALGORITHMS: dict[str, Algorithm] = {
    "ppo": Algorithm("ppo", "stable_baselines3:PPO", "ppo"),
    "sac": Algorithm("sac", "stable_baselines3:SAC", "sac"),
    "td3": Algorithm("td3", "stable_baselines3:TD3", "td3", stochastic_policy=False),
    "tqc": Algorithm("tqc", "sb3_contrib:TQC", "tqc"),
    "crossq": Algorithm("crossq", "sb3_contrib:CrossQ", "crossq"),
    # SAC with hindsight relabelling; its entries live in sac.yml under the goal-conditioned ids.
    "her": Algorithm("her", "stable_baselines3:SAC", "sac", her=True),
}

#: The ``jax`` framework's algorithms (SBX), with their YAML files in ``hyperparams/jax``.
JAX_ALGORITHMS: dict[str, Algorithm] = {
    "ppo": Algorithm("ppo", "sbx:PPO", "ppo", framework="jax"),
    "sac": Algorithm("sac", "sbx:SAC", "sac", framework="jax"),
    "td3": Algorithm("td3", "sbx:TD3", "td3", stochastic_policy=False, framework="jax"),
    "tqc": Algorithm("tqc", "sbx:TQC", "tqc", framework="jax"),
    "crossq": Algorithm("crossq", "sbx:CrossQ", "crossq", framework="jax"),
    "her": Algorithm("her", "sbx:SAC", "sac", her=True, framework="jax"),
}

ALGORITHMS_BY_FRAMEWORK: dict[str, dict[str, Algorithm]] = {"torch": ALGORITHMS, "jax": JAX_ALGORITHMS}

#: Every ``--algo`` name of any framework.
ALGORITHM_NAMES = tuple(sorted(set(ALGORITHMS) | set(JAX_ALGORITHMS)))


def check_framework(framework: str) -> str:
    """``framework`` if it is one of :data:`FRAMEWORKS`.

    Raises
    ------
    ValueError
        Naming the value and the frameworks there are.
    """
    if framework not in FRAMEWORKS:
        raise ValueError(f"unknown framework {framework!r}; choose one of {', '.join(FRAMEWORKS)}")
    return framework


def get_algorithm(name: str, framework: str = DEFAULT_FRAMEWORK) -> Algorithm:
    """Look an algorithm up by its ``--algo`` name in ``framework``.

    Nothing is imported here (see :attr:`Algorithm.cls`).

    Raises
    ------
    ValueError
        If ``framework`` is unknown, or ``name`` is not one of its algorithms
        (the message lists those it has).
    """
    available = ALGORITHMS_BY_FRAMEWORK[check_framework(framework)]
    key = str(name).lower()
    if key not in available:
        raise ValueError(
            f"unknown algorithm {name!r} for framework {framework!r}; it has {', '.join(sorted(available))}"
        )
    return available[key]
