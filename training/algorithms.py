"""The algorithms ``mobman-train`` knows and the hyper-parameter keys each accepts."""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # SB3 (and torch) are imported on first use: ``mobman-train --help`` answers at once
    from stable_baselines3.common.base_class import BaseAlgorithm

#: Keys of an rl-zoo3 hyper-parameter entry that are not constructor arguments.
ZOO_KEYS = frozenset({"n_timesteps", "policy", "n_envs", "normalize", "noise_type", "noise_std"})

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
        ``"module:Class"`` of the SB3 (or sb3-contrib) class, imported on first use
        (sb3-contrib takes seconds to import).
    hyperparams_file:
        Stem of the YAML file in ``mobman/training/hyperparams``.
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

    @property
    def cls(self) -> type[BaseAlgorithm]:
        """The algorithm class."""
        module, _, name = self.class_path.partition(":")
        return getattr(importlib.import_module(module), name)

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
            for name, parameter in inspect.signature(klass.__init__).parameters.items():
                if parameter.kind in (parameter.POSITIONAL_OR_KEYWORD, parameter.KEYWORD_ONLY):
                    keys.add(name)
            # Stop at the first constructor without **kwargs: it defines what is accepted.
            if not any(p.kind is p.VAR_KEYWORD for p in inspect.signature(klass.__init__).parameters.values()):
                break
        return frozenset(keys - _RESERVED)

    def allowed_keys(self) -> frozenset[str]:
        """Every key an entry of this algorithm's YAML file may hold."""
        keys = set(self.constructor_keys()) | ZOO_KEYS
        if not self.off_policy:
            keys -= {"noise_type", "noise_std"}
        return frozenset(keys)


ALGORITHMS: dict[str, Algorithm] = {
    "ppo": Algorithm("ppo", "stable_baselines3:PPO", "ppo"),
    "sac": Algorithm("sac", "stable_baselines3:SAC", "sac"),
    "td3": Algorithm("td3", "stable_baselines3:TD3", "td3", stochastic_policy=False),
    "tqc": Algorithm("tqc", "sb3_contrib:TQC", "tqc"),
    # SAC with hindsight relabelling; its entries live in sac.yml under the goal-conditioned ids.
    "her": Algorithm("her", "stable_baselines3:SAC", "sac", her=True),
}


def get_algorithm(name: str) -> Algorithm:
    """Look an algorithm up by its ``--algo`` name.

    Raises
    ------
    ValueError
        If ``name`` is not one of :data:`ALGORITHMS`.
    """
    key = str(name).lower()
    if key not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; choose one of {', '.join(ALGORITHMS)}")
    return ALGORITHMS[key]
