"""Run directories: their layout, atomic writes, and loading a trained policy back.

A run directory holds::

    run.json              identity and status: algo, env id, env kwargs, seed, timesteps
    config.yml            the resolved hyper-parameters (rl-zoo3 level, as in the YAML file)
    args.yml              the command-line arguments
    command.txt           every command that trained this run (the first, then each --resume)
    versions.yml          versions of Python and the packages that matter
    tensorboard/<ALGO>_1  TensorBoard events (one run, continued across resumes)
    checkpoints/          step_<n>/ {model.zip, vecnormalize.pkl, replay_buffer.pkl, rng.pkl, state.json}
                          and latest.json naming the newest complete one
    final/                model.zip (+ vecnormalize.pkl) once training has finished
    best/                 model.zip (+ vecnormalize.pkl) of the best periodic evaluation
    evaluations.npz       the periodic evaluations (as SB3's EvalCallback writes them)

Every file is written to a temporary name in its own folder and renamed
(:func:`atomic_write`), and a checkpoint folder is renamed into place only
once complete, so a killed process never leaves a half-written file behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import tempfile
import zlib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

from mobman.envs.robot import check_flag

RUN_FILE = "run.json"
RUN_FORMAT = "mobman-run"
RUN_FORMAT_VERSION = 1
CHECKPOINTS = "checkpoints"
LATEST = "latest.json"
FINAL = "final"
BEST = "best"
MODEL_FILE = "model.zip"
VECNORMALIZE_FILE = "vecnormalize.pkl"
REPLAY_BUFFER_FILE = "replay_buffer.pkl"
RNG_FILE = "rng.pkl"
STATE_FILE = "state.json"
TENSORBOARD = "tensorboard"


# ------------------------------------------------------------------ atomic writes
def atomic_write(path: str | Path, write: Callable[[IO[bytes]], Any]) -> None:
    """Write ``path`` through ``write(file)`` into a temporary file in the same folder, then rename it.

    The temporary file is flushed and fsynced before :func:`os.replace`, and
    removed if ``write`` raises.
    """
    path = Path(path)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """:func:`atomic_write` of a UTF-8 string."""
    atomic_write(path, lambda file: file.write(text.encode("utf-8")))


def atomic_write_json(path: str | Path, data: Any) -> None:
    """:func:`atomic_write` of JSON (indented, keys in insertion order)."""
    atomic_write_text(path, json.dumps(data, indent=2, default=_json_default) + "\n")


def atomic_write_pickle(path: str | Path, obj: Any) -> None:
    """:func:`atomic_write` of a pickle."""
    atomic_write(path, lambda file: pickle.dump(obj, file, protocol=pickle.HIGHEST_PROTOCOL))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (tuple, set)):
        return list(value)
    raise TypeError(f"cannot store {type(value).__name__} in JSON")


# ------------------------------------------------------------------ reading runs
def read_json(path: str | Path) -> Any:
    """The JSON document at ``path``."""
    return json.loads(Path(path).read_text())


def is_run_dir(path: str | Path) -> bool:
    """Whether ``path`` is a run directory written by ``mobman-train`` (it holds a readable ``run.json``)."""
    try:
        info = json.loads((Path(path) / RUN_FILE).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(info, dict) and info.get("format") == RUN_FORMAT


def read_run_info(run_dir: str | Path) -> dict[str, Any]:
    """The contents of ``run.json``.

    Raises
    ------
    ValueError
        If ``run_dir`` is not a run directory.
    """
    if not is_run_dir(run_dir):
        raise ValueError(f"{str(run_dir)!r} is not a mobman-train run directory (no valid {RUN_FILE})")
    return json.loads((Path(run_dir) / RUN_FILE).read_text())


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The newest complete checkpoint folder of a run, or ``None``."""
    pointer = Path(run_dir) / CHECKPOINTS / LATEST
    try:
        name = json.loads(pointer.read_text())["checkpoint"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    folder = Path(run_dir) / CHECKPOINTS / str(name)
    return folder if (folder / MODEL_FILE).is_file() else None


def model_folder(run_dir: str | Path, which: str = "last") -> Path:
    """The folder holding the model ``which`` names.

    Parameters
    ----------
    which:
        ``"last"``: the final model when training finished, else the newest
        checkpoint; ``"final"``, ``"best"`` (best periodic evaluation) or
        ``"checkpoint"`` (newest checkpoint) exactly.

    Raises
    ------
    ValueError
        If that model does not exist.
    """
    run_dir = Path(run_dir)
    choices = ("last", "final", "best", "checkpoint")
    if which not in choices:
        raise ValueError(f"which must be one of {choices}, got {which!r}")
    final = run_dir / FINAL
    best = run_dir / BEST
    checkpoint = latest_checkpoint(run_dir)
    if which == "last":
        folder = final if (final / MODEL_FILE).is_file() else checkpoint
    elif which == "final":
        folder = final if (final / MODEL_FILE).is_file() else None
    elif which == "best":
        folder = best if (best / MODEL_FILE).is_file() else None
    else:
        folder = checkpoint
    if folder is None:
        raise ValueError(f"run directory {str(run_dir)!r} holds no {which} model yet")
    return folder


class TrainedPolicy:
    """A trained SB3 model that takes raw env observations.

    ``predict`` applies the run's stored ``VecNormalize`` observation
    statistics (if it used them) before calling the model, so it fits the
    :class:`~stable_baselines3.common.type_aliases.PolicyPredictor` protocol
    on the env's own observations.

    .. note:: ``deterministic`` defaults to ``True`` here (SB3's default is
       ``False``): this object exists to score finished runs.

    With ``sample_actions=True`` every action is drawn from the policy's
    distribution whatever ``deterministic`` says, and the draws are
    reproducible: at each episode start (``episode_start`` true) the policy's
    own torch generator state is seeded from the episode's first observation,
    so an episode replays identically in any worker and in any order.  The
    draws run under :func:`torch.random.fork_rng`, so the caller's torch
    random stream is left as it was, and two such policies stepped in turn
    draw as they would alone.

    Attributes
    ----------
    model:
        The SB3 algorithm.
    obs_normalizer:
        The ``VecNormalize`` whose statistics are applied (``None`` if the run used none).
    sample_actions:
        Whether actions are sampled (seeded per episode) instead of the distribution's mode.
    algo, env_id, env_kwargs, run_dir:
        From the run's ``run.json``.
    """

    def __init__(
        self, model, obs_normalizer, info: dict[str, Any], run_dir: Path, sample_actions: bool = False
    ) -> None:
        self.model = model
        self.obs_normalizer = obs_normalizer
        self.sample_actions = check_flag("sample_actions", sample_actions)
        self.algo = str(info["algo"])
        self.env_id = str(info["env_id"])
        self.env_kwargs = dict(info.get("env_kwargs") or {})
        self.run_dir = run_dir
        self.observation_space = model.observation_space
        self.action_space = model.action_space
        self._rng_state = None  # torch CPU generator state of the sampled draws

    def normalize_obs(self, observation):
        """``observation`` as the model saw it in training."""
        if self.obs_normalizer is None or not self.obs_normalizer.norm_obs:
            return observation
        return self.obs_normalizer.normalize_obs(observation)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """Actions for one observation or a batch, as :meth:`BaseAlgorithm.predict`."""
        if not self.sample_actions:
            stream = contextlib.nullcontext()
        else:
            stream, deterministic = self._own_torch_stream(observation, episode_start), False
        with stream:
            return self.model.predict(
                self.normalize_obs(observation), state=state, episode_start=episode_start, deterministic=deterministic
            )

    @contextlib.contextmanager
    def _own_torch_stream(self, observation, episode_start):
        """Run the draws on this policy's generator state, reseeded at an episode start."""
        import torch

        with torch.random.fork_rng(devices=[]):
            if episode_start is None or np.any(episode_start) or self._rng_state is None:
                torch.manual_seed(observation_seed(observation))
            else:
                torch.set_rng_state(self._rng_state)
            yield
            self._rng_state = torch.get_rng_state()

    def __repr__(self) -> str:
        sampled = ", sample_actions=True" if self.sample_actions else ""
        return f"TrainedPolicy(algo={self.algo!r}, env_id={self.env_id!r}, run_dir={str(self.run_dir)!r}{sampled})"


def observation_seed(observation) -> int:
    """A 32-bit seed from an observation's float32 bytes (a dict's entries in key order)."""
    if isinstance(observation, Mapping):
        parts = [np.asarray(observation[key], dtype=np.float32).tobytes() for key in sorted(observation)]
    else:
        parts = [np.asarray(observation, dtype=np.float32).tobytes()]
    return zlib.crc32(b"".join(parts))


def load_policy(run_dir: str | Path, env_id: str, which: str = "last", sample_actions: bool = False) -> TrainedPolicy:
    """Load the policy of a run directory for ``env_id``.

    Parameters
    ----------
    run_dir:
        A directory written by ``mobman-train``.
    env_id:
        The env the caller will run the policy on; it must be the one the run was trained for.
    which:
        See :func:`model_folder` (default: the final model, else the newest checkpoint).
    sample_actions:
        Draw actions from the policy's distribution, seeded per episode (see :class:`TrainedPolicy`).

    Returns
    -------
    TrainedPolicy
        Its ``predict(obs)`` accepts raw env observations.

    Raises
    ------
    ValueError
        If ``run_dir`` is no run directory or holds no model, or the run was
        trained for another env id.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    from mobman.training.algorithms import get_algorithm

    sample_actions = check_flag("sample_actions", sample_actions)
    run_dir = Path(run_dir)
    info = read_run_info(run_dir)
    if info.get("env_id") != env_id:
        raise ValueError(f"run {str(run_dir)!r} was trained for {info.get('env_id')!r}, not for {env_id!r}")
    folder = model_folder(run_dir, which)
    algorithm = get_algorithm(info["algo"])
    if sample_actions and not algorithm.stochastic_policy:
        raise ValueError(
            f"run {str(run_dir)!r} is {algorithm.name}, whose policy is deterministic: sampled actions would be its "
            "actions"
        )
    # Prediction needs no replay buffer; HER's cannot even be built without an env.
    prediction_only = {"replay_buffer_class": None, "replay_buffer_kwargs": {}, "buffer_size": 1}
    custom_objects = prediction_only if algorithm.off_policy else None
    model = algorithm.cls.load(folder / MODEL_FILE, device="cpu", custom_objects=custom_objects)
    normalizer = None
    if (folder / VECNORMALIZE_FILE).is_file():
        with open(folder / VECNORMALIZE_FILE, "rb") as file:
            normalizer = pickle.load(file)
        if not isinstance(normalizer, VecNormalize):
            raise ValueError(f"{str(folder / VECNORMALIZE_FILE)!r} does not hold VecNormalize statistics")
        normalizer.training = False
    return TrainedPolicy(model, normalizer, info, run_dir, sample_actions=sample_actions)
