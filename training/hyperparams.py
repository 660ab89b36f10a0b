"""Hyper-parameter files in rl-zoo3's format: reading, checking and turning them into SB3 arguments.

A file ``hyperparams/<algo>.yml`` maps env ids to entries such as::

    mobman/Reach3R-v0:
      n_timesteps: !!float 2e6
      policy: MlpPolicy
      n_envs: 8
      normalize: true
      learning_rate: lin_3e-4
      policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=nn.Tanh)"

The same files work with ``rl_zoo3 train --gym-packages mobman.envs``; for an
installed package they live in site-packages, and ``python -m
mobman.training.hyperparams [--algo ALGO] [--framework jax]`` prints where (the folder, or
that algorithm's file, to pass to ``rl_zoo3.train -conf``).  The ``jax``
framework (SBX) has its own files in ``hyperparams/jax/``, in the same
format: SBX's ``policy_kwargs`` differ from SB3's (flax activations such as
``nn.relu`` instead of torch modules, CrossQ's batch normalisation), and
``nn.<name>`` in them names a ``flax.linen`` function.  Unlike
rl-zoo3, the strings in ``policy_kwargs``, ``normalize``, ``replay_buffer_class``
and ``replay_buffer_kwargs`` are parsed by a small literal evaluator (dicts,
lists, numbers, strings, ``nn.<Activation>``, ``HerReplayBuffer``), never by
``eval``, a key the algorithm does not accept is refused, and the values of
the known keys are checked for type and range (:func:`check_values`) before a
run directory is written, so a bad value is named at once instead of failing
mid-training.

An entry may hold rl-zoo3's ``env_kwargs``, a mapping of keyword arguments
for the env (``env_kwargs: {success_bonus: 50.0}``): ``mobman-train`` builds
the env with them, ``--env-kwargs`` taking precedence key by key, refuses a
key the env does not accept, and records the merged arguments in the run's
``run.json``, from which ``--resume`` and ``mobman-eval --policy RUN_DIR``
build the env again.
"""

from __future__ import annotations

import argparse
import ast
import copy
import math
import sys
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from mobman.training.algorithms import DEFAULT_FRAMEWORK, FRAMEWORKS, UNSUPPORTED_ZOO_KEYS, Algorithm

#: Keys whose string values rl-zoo3 turns into schedules (``lin_<value>``).
SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf")

#: Keys whose string values are Python literals (rl-zoo3 evaluates them).
LITERAL_KEYS = ("policy_kwargs", "replay_buffer_kwargs", "normalize", "replay_buffer_class")

#: Classes a literal may name, imported on first use (SB3 and torch load only when a run is built).
_CLASS_NAMES = ("HerReplayBuffer", "ReplayBuffer", "DictReplayBuffer")


def _named_class(name: str) -> type:
    from stable_baselines3 import HerReplayBuffer
    from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer

    classes = {"HerReplayBuffer": HerReplayBuffer, "ReplayBuffer": ReplayBuffer, "DictReplayBuffer": DictReplayBuffer}
    return classes[name]


NOISE_TYPES = ("normal", "ornstein-uhlenbeck")


class LinearDecay:
    """rl-zoo3's ``lin_<value>`` schedule: ``value * progress_remaining`` (1 at the start, 0 at the end).

    A class rather than a closure, so that saved models can be loaded anywhere.
    """

    def __init__(self, initial_value: float) -> None:
        self.initial_value = float(initial_value)

    def __call__(self, progress_remaining: float) -> float:
        return progress_remaining * self.initial_value

    def __repr__(self) -> str:
        return f"LinearDecay({self.initial_value!r})"


def hyperparams_folder(framework: str = DEFAULT_FRAMEWORK) -> Path:
    """The folder of the packaged YAML files of ``framework`` (``hyperparams/``, ``hyperparams/jax/``)."""
    folder = resources.files("mobman.training") / "hyperparams"
    return Path(str(folder if framework == DEFAULT_FRAMEWORK else folder / framework))


def default_hyperparams_path(algorithm: Algorithm) -> Path:
    """The YAML file shipped with the package for ``algorithm`` (in its framework's folder)."""
    return hyperparams_folder(algorithm.framework) / f"{algorithm.hyperparams_file}.yml"


def read_hyperparams_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read a whole hyper-parameter file: env id -> entry.

    Raises
    ------
    ValueError
        If the file is missing, is not YAML, or is not a mapping of mappings.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ValueError(f"cannot read hyper-parameter file {str(path)!r}: {error.strerror}") from None
    try:
        content = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ValueError(f"hyper-parameter file {str(path)!r} is not valid YAML: {error}") from None
    if not isinstance(content, dict) or not all(isinstance(v, dict) for v in content.values()):
        raise ValueError(f"hyper-parameter file {str(path)!r} must map env ids to mappings of hyper-parameters")
    return content


def check_keys(entry: Mapping[str, Any], algorithm: Algorithm, where: str) -> None:
    """Refuse keys that ``algorithm`` does not accept.

    Raises
    ------
    ValueError
        Naming the first offending key and where it came from.
    """
    allowed = algorithm.allowed_keys()
    for key in entry:
        if key in UNSUPPORTED_ZOO_KEYS:
            raise ValueError(f"{where}: rl-zoo3 key {key!r} is not supported by mobman-train")
        if key not in allowed:
            raise ValueError(
                f"{where}: unknown hyper-parameter {key!r} for {algorithm.name}; "
                f"allowed keys: {', '.join(sorted(allowed))}"
            )


def load_hyperparams(
    algorithm: Algorithm,
    env_id: str,
    overrides: Mapping[str, Any] | None = None,
    path: str | Path | None = None,
) -> dict[str, Any]:
    """The raw (YAML-level) hyper-parameters of ``algorithm`` on ``env_id``, with ``overrides`` applied.

    Parameters
    ----------
    algorithm:
        From :func:`mobman.training.algorithms.get_algorithm`.
    env_id:
        The key looked up in the file.
    overrides:
        Values replacing (or adding to) the file's entry, checked like it.
    path:
        A hyper-parameter file; the packaged one when ``None``.

    Returns
    -------
    dict
        Sorted by key, values as written in YAML (``lin_3e-4`` stays a string):
        this is what a run directory stores as ``config.yml``.

    Raises
    ------
    ValueError
        If the file has no entry for ``env_id``, a key is unknown or a value
        has the wrong type or range (see :func:`check_values`).
    """
    path = Path(path) if path is not None else default_hyperparams_path(algorithm)
    content = read_hyperparams_file(path)
    if env_id not in content:
        raise ValueError(
            f"no hyper-parameters for {algorithm.name} on {env_id!r} in {path.name}; "
            f"it has entries for {', '.join(sorted(content)) or 'nothing'}"
        )
    entry = copy.deepcopy(content[env_id])
    where = f"{path.name}[{env_id}]"
    check_keys(entry, algorithm, where)
    check_values(entry, algorithm, where)
    if overrides:
        check_keys(overrides, algorithm, "--hyperparams")
        check_values(overrides, algorithm, "--hyperparams")
        entry.update(copy.deepcopy(dict(overrides)))
    return {key: entry[key] for key in sorted(entry)}


def parse_literal(text: str, key: str, framework: str = DEFAULT_FRAMEWORK) -> Any:
    """Evaluate the restricted Python literal rl-zoo3 allows in ``policy_kwargs`` and friends.

    Accepted: numbers, strings, ``True``/``False``/``None``, lists, tuples,
    ``{...}`` and ``dict(...)`` (also nested), ``nn.<Module>`` (for
    ``framework="jax"``: ``nn.<function>`` of ``flax.linen``, e.g.
    ``nn.relu``) and the replay buffer classes by name.

    Raises
    ------
    ValueError
        Naming ``key`` and the part of ``text`` that is not allowed.
    """
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as error:
        raise ValueError(f"hyper-parameter {key!r}: cannot parse {text!r} ({error.msg})") from None
    return _evaluate(tree.body, key, text, framework)


def _evaluate(node: ast.AST, key: str, text: str, framework: str = DEFAULT_FRAMEWORK) -> Any:
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        value = _evaluate(node.operand, key, text, framework)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return -value if isinstance(node.op, ast.USub) else value
    elif isinstance(node, (ast.List, ast.Tuple)):
        items = [_evaluate(item, key, text, framework) for item in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    elif isinstance(node, ast.Dict):
        keys = [k for k in node.keys if k is not None]  # None: a ** unpacking
        if len(keys) == len(node.keys):
            pairs = zip(keys, node.values, strict=True)
            return {_evaluate(k, key, text, framework): _evaluate(v, key, text, framework) for k, v in pairs}
    elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args:
        if all(keyword.arg is not None for keyword in node.keywords):
            return {keyword.arg: _evaluate(keyword.value, key, text, framework) for keyword in node.keywords}
    elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "nn":
        if framework == "jax":
            from flax import linen

            function = getattr(linen, node.attr, None)
            if callable(function) and not isinstance(function, type) and not node.attr.startswith("_"):
                return function
            raise ValueError(
                f"hyper-parameter {key!r}: {node.attr!r} in {text!r} is no flax.linen function (the jax framework's "
                "activations are functions such as nn.relu or nn.tanh)"
            )
        from torch import nn

        module = getattr(nn, node.attr, None)
        if isinstance(module, type) and issubclass(module, nn.Module):
            return module
    elif isinstance(node, ast.Name) and node.id in _CLASS_NAMES:
        return _named_class(node.id)
    raise ValueError(
        f"hyper-parameter {key!r}: {ast.get_source_segment(text.strip(), node)!r} is not allowed in {text!r}"
    )


def parse_schedule(value: Any, key: str) -> Any:
    """``lin_<x>`` -> :class:`LinearDecay`, a number -> a float; anything else is refused."""
    if isinstance(value, str):
        kind, _, number = value.partition("_")
        try:
            initial = float(number)
        except ValueError:
            initial = None
        if kind != "lin" or initial is None:
            raise ValueError(f"hyper-parameter {key!r}: {value!r} is neither a number nor 'lin_<number>'")
        return LinearDecay(initial)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    raise ValueError(f"hyper-parameter {key!r}: {value!r} is neither a number nor 'lin_<number>'")


def normalize_kwargs(value: Any, gamma: float | None) -> dict[str, Any] | None:
    """VecNormalize keyword arguments from a ``normalize`` entry (``None``: do not normalise).

    As in rl-zoo3 the reward discount follows the algorithm's ``gamma``.
    """
    if isinstance(value, str):
        value = parse_literal(value, "normalize")
    if value is False or value is None:
        return None
    if value is True:
        kwargs: dict[str, Any] = {}
    elif isinstance(value, dict):
        allowed = {"norm_obs", "norm_reward", "clip_obs", "clip_reward", "epsilon", "norm_obs_keys"}
        unknown = set(value) - allowed
        if unknown:
            raise ValueError(f"hyper-parameter 'normalize': unknown VecNormalize keys {sorted(unknown)}")
        kwargs = dict(value)
    else:
        raise ValueError(f"hyper-parameter 'normalize' must be a bool or a dict, got {value!r}")
    if gamma is not None:
        kwargs["gamma"] = float(gamma)
    return kwargs


def to_int(value: Any, key: str, minimum: int = 1) -> int:
    """An integer-valued hyper-parameter (YAML may write ``!!float 1e6``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) != int(value):
        raise ValueError(f"hyper-parameter {key!r} must be an integer, got {value!r}")
    if int(value) < minimum:
        raise ValueError(f"hyper-parameter {key!r} must be >= {minimum}, got {value!r}")
    return int(value)


# ------------------------------------------------------------------ value checks
def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _is_integer(value: Any) -> bool:
    return _is_number(value) and float(value) == int(value)


def _integer_at_least(minimum: int):
    return lambda value: _is_integer(value) and int(value) >= minimum, f"an integer >= {minimum}"


def _in_unit_interval():
    return lambda value: _is_number(value) and 0.0 <= value <= 1.0, "a number in [0, 1]"


def _at_least_zero():
    return lambda value: _is_number(value) and value >= 0.0, "a number >= 0"


def _above_zero():
    return lambda value: _is_number(value) and value > 0.0, "a number > 0"


def _boolean():
    return lambda value: isinstance(value, bool), "true or false"


def _positive_schedule(value: Any) -> bool:
    if isinstance(value, str):
        kind, _, number = value.partition("_")
        try:
            initial = float(number)
        except ValueError:
            return False
        return kind == "lin" and math.isfinite(initial) and initial > 0.0
    return _is_number(value) and value > 0.0


def _train_freq(value: Any) -> bool:
    if isinstance(value, (list, tuple)) and len(value) == 2:
        return _is_integer(value[0]) and int(value[0]) >= 1 and value[1] in ("step", "episode")
    return _is_integer(value) and int(value) >= 1


def _ent_coef(value: Any) -> bool:
    if isinstance(value, str):
        if value == "auto":
            return True
        kind, _, number = value.partition("_")
        try:
            return kind == "auto" and math.isfinite(float(number)) and float(number) > 0.0
        except ValueError:
            return False
    return _is_number(value) and value >= 0.0


_SCHEDULE = (_positive_schedule, "a number > 0 or 'lin_<number > 0>'")

#: key -> (test, what the value must be); a key an algorithm does not accept is refused earlier by check_keys.
VALUE_CHECKS: dict[str, tuple[Any, str]] = {
    "n_timesteps": _integer_at_least(1),
    "n_envs": _integer_at_least(1),
    "n_steps": _integer_at_least(1),
    "batch_size": _integer_at_least(1),
    "n_epochs": _integer_at_least(1),
    "buffer_size": _integer_at_least(1),
    "learning_starts": _integer_at_least(0),
    "target_update_interval": _integer_at_least(1),
    "policy_delay": _integer_at_least(1),
    "stats_window_size": _integer_at_least(1),
    "top_quantiles_to_drop_per_net": _integer_at_least(0),
    "sde_sample_freq": _integer_at_least(-1),
    "gradient_steps": (lambda v: _is_integer(v) and (int(v) == -1 or int(v) >= 1), "-1 or an integer >= 1"),
    "train_freq": (_train_freq, "an integer >= 1 or [integer >= 1, 'step' | 'episode']"),
    "gamma": _in_unit_interval(),
    "gae_lambda": _in_unit_interval(),
    "tau": _in_unit_interval(),
    "learning_rate": _SCHEDULE,
    "clip_range": _SCHEDULE,
    "clip_range_vf": (lambda v: v is None or _positive_schedule(v), "null, a number > 0 or 'lin_<number > 0>'"),
    "vf_coef": _at_least_zero(),
    "max_grad_norm": _above_zero(),
    "target_kl": (lambda v: v is None or (_is_number(v) and v > 0.0), "null or a number > 0"),
    "target_policy_noise": _at_least_zero(),
    "target_noise_clip": _at_least_zero(),
    "target_entropy": (lambda v: v == "auto" or _is_number(v), "'auto' or a finite number"),
    "normalize_advantage": _boolean(),
    "use_sde": _boolean(),
    "use_sde_at_warmup": _boolean(),
    "optimize_memory_usage": _boolean(),
    "noise_std": _at_least_zero(),
    "noise_type": (lambda v: v in NOISE_TYPES, f"one of {NOISE_TYPES}"),
    "policy": (lambda v: isinstance(v, str) and bool(v), "a policy name such as 'MlpPolicy'"),
    "env_kwargs": (
        lambda v: isinstance(v, dict) and all(isinstance(k, str) for k in v),
        "a mapping of the env's keyword arguments",
    ),
}


def check_values(entry: Mapping[str, Any], algorithm: Algorithm, where: str) -> None:
    """Refuse a value of a known key with the wrong type or range, naming key and value.

    ``ent_coef`` is a number >= 0 for every algorithm and may also be
    ``"auto"`` / ``"auto_<initial>"`` for the off-policy ones; strings of
    ``policy_kwargs`` and friends are checked when they are parsed
    (:func:`parse_literal`).

    Raises
    ------
    ValueError
        ``"<where>: hyper-parameter 'gamma' must be a number in [0, 1], got 5.0"``.
    """
    for key, value in entry.items():
        if key == "ent_coef":
            if algorithm.off_policy:
                test, expected = _ent_coef, "a number >= 0, 'auto' or 'auto_<number > 0>'"
            else:
                test, expected = _at_least_zero()
        elif key in VALUE_CHECKS:
            test, expected = VALUE_CHECKS[key]
        else:
            continue
        if not test(value):
            raise ValueError(f"{where}: hyper-parameter {key!r} must be {expected}, got {value!r}")


# ------------------------------------------------------------------ where the files are
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mobman.training.hyperparams",
        description=(
            "Print where the packaged hyper-parameter YAML files are installed: the folder, or with --algo that "
            "algorithm's file (e.g. for rl_zoo3.train -conf)."
        ),
    )
    from mobman.training.algorithms import ALGORITHM_NAMES as ALGORITHMS

    parser.add_argument("--algo", type=str.lower, choices=sorted(ALGORITHMS), help="print this algorithm's file")
    parser.add_argument("--framework", choices=FRAMEWORKS, default=DEFAULT_FRAMEWORK, help="torch (default) or jax")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Print the folder of the packaged YAML files, or one algorithm's file; returns the exit status."""
    from mobman.training.algorithms import get_algorithm

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.algo is None:
        print(hyperparams_folder(args.framework))
    else:
        try:
            algorithm = get_algorithm(args.algo, args.framework)
        except ValueError as error:
            parser.error(str(error))
        print(default_hyperparams_path(algorithm))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
