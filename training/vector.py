"""An SB3 ``VecEnv`` over a Gymnasium vector env (``mobman-train --vec-env native``).

:class:`GymnasiumVecEnv` lets SB3 train on one :class:`gymnasium.vector.VectorEnv`
(a native vector env registered as an id's ``vector_entry_point``, or
Gymnasium's ``SyncVectorEnv``) as it trains on a ``DummyVecEnv`` of
``Monitor``-wrapped envs: the same observations, rewards, dones and per-env
infos for the same seeds.  Gymnasium's ``SAME_STEP`` autoreset gives what
SB3 expects, a finished row's observation already being the first one of its
next episode; the row's last observation and info come from
``info["final_obs"]`` and ``info["final_info"]``.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from copy import deepcopy
from typing import Any, Protocol, TypeGuard, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

#: Keys of a ``SAME_STEP`` vector info that hold a finished row's last observation and info.
FINAL_KEYS = ("final_obs", "final_info")


class GymnasiumVecEnv(VecEnv):
    """SB3's ``VecEnv`` API over a Gymnasium vector env whose autoreset mode is ``SAME_STEP``.

    What SB3 gets matches ``DummyVecEnv([Monitor(env, info_keywords=...), ...])``:

    * :meth:`reset` seeds row ``i`` with ``s + i`` after :meth:`seed` ``(s)``, once, as
      ``DummyVecEnv`` does; :attr:`reset_infos` holds each row's reset info.
    * :meth:`step_wait` returns float32 rewards, boolean dones (terminated or
      truncated) and one info dict per row, holding that row's entries of the
      vector info (the ``_key`` masks dropped, nested dicts split the same way).
      A finished row's info is the info of its last step (from
      ``info["final_info"]``) with ``terminal_observation`` (from
      ``info["final_obs"]``) and Monitor's ``episode`` dict: return ``r``
      (rounded to 6 decimals), length ``l``, wall time ``t`` since construction,
      and each of ``info_keywords`` from the last step's info.  Its reset info
      goes to :attr:`reset_infos`.  Every row's info has ``TimeLimit.truncated``
      (truncated and not terminated).
    * Dict observation spaces give a dict of arrays with a leading batch axis.

    Attributes and methods reach the rows' own envs where the vector env has
    them (Gymnasium's ``SyncVectorEnv``, under any vector wrappers: its
    ``envs``), exactly as ``DummyVecEnv`` reaches its envs.  Otherwise a
    vector env with Gymnasium's per-row ``get_attr(name)`` and
    ``set_attr(name, values)`` (one value per row, as ``AsyncVectorEnv`` has
    them) is asked through those by :meth:`get_attr` and :meth:`set_attr`;
    that is how a native vector env lets checkpoints hold each row's
    ``np_random``.  Any other vector env is one object holding every row, so
    there :meth:`get_attr` returns its attribute once per requested index,
    :meth:`set_attr` sets it on the object
    (for every row, whatever the indices), :meth:`env_method` calls the method
    once and gives its result for each requested index, and
    :meth:`env_is_wrapped` says whether the vector wrappers around it include
    ``wrapper_class``.  Since episodes are recorded here as ``Monitor`` records
    them, :meth:`env_is_wrapped` is ``True`` for ``Monitor`` (as SB3's
    ``evaluate_policy`` asks).

    Parameters
    ----------
    env:
        The vector env, e.g. ``gym.make_vec(id, num_envs=n, vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})``.  Closed by :meth:`close`.
    info_keywords:
        Keys of the last step's info copied into ``episode``, as ``Monitor``'s ``info_keywords``.

    Raises
    ------
    TypeError
        If ``env`` is not a Gymnasium ``VectorEnv``.
    ValueError
        If its ``metadata["autoreset_mode"]`` is not ``AutoresetMode.SAME_STEP``.

    .. warning::
        A native vector env without per-row ``get_attr``/``set_attr`` is
        checkpointed with its one ``np_random``; resuming replays its rows'
        randomness exactly only if the rows draw from that generator.
    """

    def __init__(self, env: VectorEnv, info_keywords: Sequence[str] = ()) -> None:
        if not isinstance(env, VectorEnv):
            raise TypeError(f"GymnasiumVecEnv wraps a gymnasium.vector.VectorEnv, got {type(env).__name__}")
        mode = env.metadata.get("autoreset_mode")
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(
                f"GymnasiumVecEnv needs a vector env with autoreset_mode AutoresetMode.SAME_STEP, got {mode!r} "
                "(gym.make_vec(..., vector_kwargs={'autoreset_mode': AutoresetMode.SAME_STEP}), or "
                "autoreset_mode=AutoresetMode.SAME_STEP for a vector_entry_point)"
            )
        self.env = env
        self.info_keywords = tuple(info_keywords)
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self.metadata = env.metadata
        self._actions: np.ndarray | None = None
        self._t_start = time.time()
        # Each row's episode return and length so far: float64 sums in step order, as Monitor's sum of its list.
        self._episode_returns = np.zeros(self.num_envs)
        self._episode_lengths = np.zeros(self.num_envs, dtype=np.int64)

    # ------------------------------------------------------------ stepping
    def reset(self) -> VecEnvObs:
        # a per-row list of seeds is what Gymnasium's vector envs take, beyond VectorEnv.reset's annotation
        seed: Any = self._vector_seed()
        observations, info = self.env.reset(seed=seed, options=self._vector_options())
        self.reset_infos = [_row_info(info, index) for index in range(self.num_envs)]
        self._episode_returns[:] = 0.0
        self._episode_lengths[:] = 0
        self._reset_seeds()
        self._reset_options()
        return self._copied_obs(observations)

    def step_async(self, actions: np.ndarray) -> None:
        """Keep ``actions`` (shape ``(num_envs, *action_space.shape)``) for :meth:`step_wait`.

        Raises
        ------
        ValueError
            If the batch has another shape.
        """
        actions = np.asarray(actions)
        expected = self.env.action_space.shape
        if expected is not None and actions.shape != expected:
            raise ValueError(
                f"actions of shape {actions.shape}, expected {expected} ({self.num_envs} rows of {self.action_space})"
            )
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        observations, rewards, terminated, truncated, info = self.env.step(self._actions)
        self._actions = None
        terminated = np.asarray(terminated, dtype=bool)
        truncated = np.asarray(truncated, dtype=bool)
        dones = terminated | truncated
        self._episode_returns += np.asarray(rewards, dtype=np.float64)
        self._episode_lengths += 1
        infos = _copied_row_infos(info, self.num_envs)
        time_limit = (truncated & ~terminated).tolist()
        for index in np.flatnonzero(dones).tolist():
            self.reset_infos[index] = infos[index]
            infos[index] = deepcopy(self._final_row(info, index))
        for row, truncated_by_time in zip(infos, time_limit, strict=True):
            row["TimeLimit.truncated"] = truncated_by_time
        return self._copied_obs(observations), np.asarray(rewards, dtype=np.float32), dones, infos

    def _final_row(self, info: dict[str, Any], index: int) -> dict[str, Any]:
        """A finished row's info: its last step's info, ``episode`` and ``terminal_observation``."""
        if not all(key in info and _present(info, key, index) for key in FINAL_KEYS):
            raise ValueError(
                f"row {index} ended but the vector info holds no final_obs/final_info for it (keys: {sorted(info)}); "
                "is the vector env's autoreset mode really SAME_STEP?"
            )
        row = _row_info(info["final_info"], index)
        episode = {
            "r": round(float(self._episode_returns[index]), 6),
            "l": int(self._episode_lengths[index]),
            "t": round(time.time() - self._t_start, 6),
        }
        for key in self.info_keywords:
            episode[key] = row[key]
        row["episode"] = episode
        row["terminal_observation"] = _row_obs(info["final_obs"], index)
        self._episode_returns[index] = 0.0
        self._episode_lengths[index] = 0
        return row

    def _vector_seed(self) -> int | list[int | None] | None:
        """The ``seed`` of the vector env's reset for :attr:`_seeds` (``s`` for ``s, s + 1, ...``)."""
        seeds = list(self._seeds)
        if all(seed is None for seed in seeds):
            return None
        if seeds[0] is not None and seeds == [seeds[0] + index for index in range(self.num_envs)]:
            return int(seeds[0])
        return seeds

    def _vector_options(self) -> dict[str, Any] | None:
        """The ``options`` of the vector env's reset: one dict for every row.

        Raises
        ------
        ValueError
            If :meth:`set_options` gave the rows different options (a vector env resets with one dict).
        """
        options = [dict(option) for option in self._options]
        if not any(options):
            return None
        if any(option != options[0] for option in options):
            raise ValueError(f"a vector env resets every row with the same options, got {options}")
        return deepcopy(options[0])

    def _copied_obs(self, observations: Any) -> VecEnvObs:
        """The batch as SB3 takes it: a copy, in the observation space's dtype (a dict of arrays for a Dict space)."""
        space = self.observation_space
        if isinstance(space, spaces.Dict):
            return {key: np.array(observations[key], dtype=space[key].dtype) for key in space.spaces}
        if isinstance(space, spaces.Tuple):
            return tuple(np.array(part, dtype=sub.dtype) for part, sub in zip(observations, space.spaces, strict=True))
        return np.array(observations, dtype=space.dtype)

    # ------------------------------------------------------------ attributes
    def _row_envs(self, indices: VecEnvIndices) -> list[gym.Env] | None:
        """The envs of the requested rows, where the vector env holds one per row (``None`` for a native one)."""
        envs = getattr(self.env.unwrapped, "envs", None)
        if not isinstance(envs, (list, tuple)) or len(envs) != self.num_envs:
            return None
        return [envs[index] for index in self._get_indices(indices)]

    def _vector_levels(self) -> list[VectorEnv]:
        """The vector env and the ones it wraps, outermost first."""
        levels = [self.env]
        while isinstance(levels[-1], VectorWrapper):
            levels.append(levels[-1].env)
        return levels

    def _vector_attr(self, name: str) -> Any:
        for level in self._vector_levels():
            try:
                return getattr(level, name)
            except AttributeError:
                continue
        raise AttributeError(f"{type(self.env).__name__} has no attribute {name!r}")

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        envs = self._row_envs(indices)
        if envs is not None:
            return [env.get_wrapper_attr(attr_name) for env in envs]
        if _has_row_attributes(self.env):
            values = self.env.get_attr(attr_name)
            return [values[index] for index in self._get_indices(indices)]
        value = self._vector_attr(attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        envs = self._row_envs(indices)
        if envs is not None:
            for env in envs:
                setattr(env, attr_name, value)
            return
        if _has_row_attributes(self.env):
            rows = list(self._get_indices(indices))
            values = [value] * self.num_envs if len(set(rows)) == self.num_envs else list(self.env.get_attr(attr_name))
            for index in rows:
                values[index] = value
            self.env.set_attr(attr_name, values)
            return
        owner = next((level for level in self._vector_levels() if hasattr(level, attr_name)), self.env)
        setattr(owner, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        envs = self._row_envs(indices)
        if envs is not None:
            return [env.get_wrapper_attr(method_name)(*method_args, **method_kwargs) for env in envs]
        result = self._vector_attr(method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        count = len(list(self._get_indices(indices)))
        if issubclass(Monitor, wrapper_class):
            return [True] * count
        envs = self._row_envs(indices)
        if envs is not None:
            return [is_wrapped(env, wrapper_class) for env in envs]
        wrapped = any(isinstance(level, wrapper_class) for level in self._vector_levels())
        return [wrapped] * count

    # ------------------------------------------------------------ rendering, closing
    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            warnings.warn(f"the render mode is {self.render_mode}, but images need 'rgb_array'", stacklevel=2)
            return [None] * self.num_envs
        frames = self.env.render()
        if frames is None:
            return [None] * self.num_envs
        if isinstance(frames, np.ndarray) and frames.ndim == 3:
            return [frames]  # one picture of every row
        return list(cast(Sequence[np.ndarray], frames))  # one picture per row

    def close(self) -> None:
        self.env.close()


class _RowAttributes(Protocol):
    """Gymnasium's per-row attribute access of its sync and async vector envs."""

    def get_attr(self, name: str) -> tuple[Any, ...]: ...

    def set_attr(self, name: str, values: list[Any] | tuple[Any, ...] | Any) -> None: ...


def _has_row_attributes(env: VectorEnv) -> TypeGuard[_RowAttributes]:
    """Whether ``env`` has Gymnasium's per-row ``get_attr(name)`` and ``set_attr(name, values)``."""
    return callable(getattr(env, "get_attr", None)) and callable(getattr(env, "set_attr", None))


def _present(info: dict[str, Any], key: str, index: int) -> bool:
    """Whether row ``index`` has ``info[key]`` (its ``_key`` mask, where there is one)."""
    mask = info.get(f"_{key}")
    return mask is None or bool(mask[index])


def _row_info(info: dict[str, Any], index: int) -> dict[str, Any]:
    """Row ``index`` of a vector info: the entries its masks mark present, without the masks and ``FINAL_KEYS``."""
    row = {}
    for key, value in info.items():
        if key in FINAL_KEYS or (key.startswith("_") and key[1:] in info) or not _present(info, key, index):
            continue
        if isinstance(value, dict):
            row[key] = _row_info(value, index)
        elif isinstance(value, (np.ndarray, list, tuple)):
            row[key] = value[index]
        else:
            row[key] = value  # one value for every row
    return row


def _copied_row_infos(info: dict[str, Any], num_envs: int) -> list[dict[str, Any]]:
    """Every row's :func:`_row_info`, as copies the vector env cannot change later.

    The same dicts as ``deepcopy([_row_info(info, i) for i in range(num_envs)])``,
    built key by key: each array is copied once and cut into its rows, so a
    step of many rows costs a few array copies rather than one deep copy per row.
    """
    rows: list[dict[str, Any]] = [{} for _ in range(num_envs)]
    for key, value in info.items():
        if key in FINAL_KEYS or (key.startswith("_") and key[1:] in info):
            continue
        mask = info.get(f"_{key}")
        present = range(num_envs) if mask is None else np.flatnonzero(mask).tolist()
        if isinstance(value, np.ndarray):
            column = list(np.array(value))
            for index in present:
                rows[index][key] = column[index]
        else:
            for index in present:
                rows[index][key] = deepcopy(_row_info({key: value}, index)[key])
    return rows


def _row_obs(observations: Any, index: int) -> Any:
    """Row ``index`` of ``final_obs``: an object array of each row's observation, or a batch (a dict of batches)."""
    if isinstance(observations, dict):
        return {key: _row_obs(value, index) for key, value in observations.items()}
    return observations[index]
