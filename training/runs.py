"""Run directories: their layout, integrity checks, and loading a trained policy back.

A run directory's files and folders are named by :class:`RunLayout`, and only there.

Every file is written to a temporary name in its own folder and renamed
(:func:`mobman.eval.storage.atomic_write`), and a checkpoint folder is
renamed into place only once complete.  Each model folder ends with a
``manifest.json`` (written last) giving the name, size and SHA-256 of every
other file in it; a folder whose files do not match its manifest is
incomplete and is never trusted: :func:`find_checkpoint` skips it, naming it
and why, in favour of the newest complete one.

.. warning:: A run directory is code.  ``model.zip`` (SB3's format),
   ``vecnormalize.pkl``, ``replay_buffer.pkl`` and ``rng.pkl`` are pickles,
   and unpickling runs whatever the file says, like SB3's zip files and
   torch's pickles.  The checks here (``run.json``'s format, the manifest,
   the env id, the spaces) run before anything is unpickled and catch
   corruption and mix-ups, not malice: only load runs you trust.
"""

from __future__ import annotations

import hashlib
import json
import re
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import yaml

from mobman.envs.robot import check_flag
from mobman.eval.storage import LOCK_FILE, read_json, write_json
from mobman.training.sampling import EpisodeNoise, check_samplable, pad_batch, padded_rows, sampled_actions

RUN_FORMAT = "mobman-run"
#: 1: no manifests, no spaces in run.json; 2: both.
RUN_FORMAT_VERSION = 2
MANIFEST_FORMAT = "mobman-manifest"


@dataclass(frozen=True)
class RunLayout:
    """Where everything in a run directory lives: the one place its file and folder names are defined.

    A run directory holds::

        run.json              identity and status: framework (torch or jax), algo, env id, env kwargs,
                              seed, timesteps, the observation and action spaces, the last session's
                              steps/s and the training wall time of every session so far (plain JSON)
        config.yml            the resolved hyper-parameters (rl-zoo3 level, as in the YAML file)
        args.yml              the command-line arguments
        command.txt           every command that trained this run (the first, then each --resume)
        versions.yml          versions of Python and the packages that matter
        tensorboard/<ALGO>_1  TensorBoard events (one run, continued across resumes)
        checkpoints/          step_<n>/ {model.zip, vecnormalize.pkl, replay_buffer.pkl, rng.pkl, state.json,
                              manifest.json} and latest.json naming the newest one written
        final/                model.zip (+ vecnormalize.pkl, manifest.json) once training has finished
        best/                 model.zip (+ vecnormalize.pkl, manifest.json) of the best periodic evaluation
        evaluations.npz       the periodic evaluations (as SB3's EvalCallback writes them)
        .lock                 held (``flock``) by the process training the run

    The class attributes are the names; an instance joins them to one run directory's ``root``.
    """

    root: Path

    RUN_FILE: ClassVar[str] = "run.json"
    CONFIG_FILE: ClassVar[str] = "config.yml"
    ARGS_FILE: ClassVar[str] = "args.yml"
    COMMAND_FILE: ClassVar[str] = "command.txt"
    VERSIONS_FILE: ClassVar[str] = "versions.yml"
    TENSORBOARD: ClassVar[str] = "tensorboard"
    CHECKPOINTS: ClassVar[str] = "checkpoints"
    LATEST: ClassVar[str] = "latest.json"
    FINAL: ClassVar[str] = "final"
    BEST: ClassVar[str] = "best"
    EVALUATIONS_FILE: ClassVar[str] = "evaluations.npz"
    #: The lock every folder that one process at a time writes has (:func:`mobman.eval.storage.exclusive_lock`).
    LOCK_FILE: ClassVar[str] = LOCK_FILE
    #: Files of a model folder (``final/``, ``best/``, a checkpoint).
    MODEL_FILE: ClassVar[str] = "model.zip"
    VECNORMALIZE_FILE: ClassVar[str] = "vecnormalize.pkl"
    REPLAY_BUFFER_FILE: ClassVar[str] = "replay_buffer.pkl"
    RNG_FILE: ClassVar[str] = "rng.pkl"
    STATE_FILE: ClassVar[str] = "state.json"
    MANIFEST_FILE: ClassVar[str] = "manifest.json"
    #: A checkpoint folder is ``step_<n>``, ``n`` its step count (zero-padded to 12 digits when written).
    CHECKPOINT_PREFIX: ClassVar[str] = "step_"
    #: The files a new run writes before it trains (removed again if it cannot even start).
    IDENTITY_FILES: ClassVar[tuple[str, ...]] = (RUN_FILE, CONFIG_FILE, ARGS_FILE, VERSIONS_FILE, COMMAND_FILE)

    def __init__(self, root: str | Path) -> None:
        object.__setattr__(self, "root", Path(root))

    @property
    def run_file(self) -> Path:
        return self.root / self.RUN_FILE

    @property
    def config_file(self) -> Path:
        return self.root / self.CONFIG_FILE

    @property
    def args_file(self) -> Path:
        return self.root / self.ARGS_FILE

    @property
    def command_file(self) -> Path:
        return self.root / self.COMMAND_FILE

    @property
    def versions_file(self) -> Path:
        return self.root / self.VERSIONS_FILE

    @property
    def tensorboard(self) -> Path:
        return self.root / self.TENSORBOARD

    @property
    def checkpoints(self) -> Path:
        return self.root / self.CHECKPOINTS

    @property
    def latest(self) -> Path:
        """``checkpoints/latest.json``, naming the checkpoint written last."""
        return self.checkpoints / self.LATEST

    @property
    def final(self) -> Path:
        return self.root / self.FINAL

    @property
    def best(self) -> Path:
        return self.root / self.BEST

    @property
    def evaluations(self) -> Path:
        return self.root / self.EVALUATIONS_FILE

    @classmethod
    def checkpoint_name(cls, steps: int) -> str:
        """The folder name of the checkpoint at ``steps`` steps."""
        return f"{cls.CHECKPOINT_PREFIX}{int(steps):012d}"

    @classmethod
    def checkpoint_step(cls, name: str) -> int | None:
        """The step count in a checkpoint folder's name, or ``None`` for another name."""
        match = re.fullmatch(rf"{re.escape(cls.CHECKPOINT_PREFIX)}(\d+)", name)
        return int(match.group(1)) if match else None

    def checkpoint(self, steps: int) -> Path:
        """The folder of the checkpoint at ``steps`` steps."""
        return self.checkpoints / self.checkpoint_name(steps)

    def temporary_checkpoint(self, steps: int) -> Path:
        """The hidden folder a checkpoint is written into before it is renamed into place."""
        return self.checkpoints / f".{self.checkpoint_name(steps)}.tmp"

    def temporary_checkpoints(self) -> list[Path]:
        """Temporary checkpoint folders an interrupted save left behind."""
        if not self.checkpoints.is_dir():
            return []
        return sorted(self.checkpoints.glob(f".{self.CHECKPOINT_PREFIX}*.tmp"))


#: The names of :class:`RunLayout`, kept under these module names for the modules that import them from here.
RUN_FILE = RunLayout.RUN_FILE
CHECKPOINTS = RunLayout.CHECKPOINTS
LATEST = RunLayout.LATEST
FINAL = RunLayout.FINAL
BEST = RunLayout.BEST
MODEL_FILE = RunLayout.MODEL_FILE
VECNORMALIZE_FILE = RunLayout.VECNORMALIZE_FILE
REPLAY_BUFFER_FILE = RunLayout.REPLAY_BUFFER_FILE
RNG_FILE = RunLayout.RNG_FILE
STATE_FILE = RunLayout.STATE_FILE
MANIFEST_FILE = RunLayout.MANIFEST_FILE
TENSORBOARD = RunLayout.TENSORBOARD

#: Files a checkpoint cannot be resumed without (``vecnormalize.pkl`` and ``replay_buffer.pkl`` are optional).
CHECKPOINT_REQUIRED = (MODEL_FILE, RNG_FILE, STATE_FILE)

#: JSON written atomically (:func:`mobman.eval.storage.write_json`); kept under this name for the modules that
#: import it from here.
atomic_write_json = write_json


# ------------------------------------------------------------------ manifests
def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_manifest(folder: str | Path) -> None:
    """Write ``folder/manifest.json``: name, size and SHA-256 of every other (non-hidden) file in ``folder``.

    Written last, atomically, so a folder with a manifest that matches its
    files is complete.
    """
    folder = Path(folder)
    files = {
        path.name: {"size": path.stat().st_size, "sha256": _sha256(path)}
        for path in sorted(folder.iterdir())
        if path.is_file() and not path.name.startswith(".") and path.name != MANIFEST_FILE
    }
    write_json(folder / MANIFEST_FILE, {"format": MANIFEST_FORMAT, "version": 1, "files": files})


def manifest_problem(folder: str | Path, required: tuple[str, ...] = (MODEL_FILE,), legacy: bool = False) -> str | None:
    """Why ``folder`` is not a complete model folder, or ``None`` if it is.

    Reads only ``manifest.json`` (JSON) and hashes the files it lists;
    nothing is unpickled.

    Parameters
    ----------
    required:
        Files that must be listed in the manifest.
    legacy:
        The folder comes from a run written before manifests existed
        (``run.json`` format version 1): without a manifest, the required
        files must exist and ``model.zip`` must be a readable zip archive.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return "it does not exist"
    manifest_path = folder / MANIFEST_FILE
    if not manifest_path.is_file():
        if not legacy:
            return f"it has no {MANIFEST_FILE} (a checkpoint interrupted while it was written)"
        missing = [name for name in required if not (folder / name).is_file()]
        if missing:
            return f"{missing[0]} is missing"
        if not zipfile.is_zipfile(folder / MODEL_FILE):
            return f"{MODEL_FILE} is not a zip archive (truncated?)"
        return None
    try:
        manifest = read_json(manifest_path)
        files = manifest["files"]
        if manifest.get("format") != MANIFEST_FORMAT or not isinstance(files, dict):
            raise ValueError("not a manifest")
    except (OSError, ValueError, KeyError, TypeError) as error:
        return f"its {MANIFEST_FILE} is unreadable ({error})"
    for name in required:
        if name not in files:
            return f"{name} is missing from its manifest"
    for name, expected in files.items():
        path = folder / str(name)
        if not path.is_file():
            return f"{name} is missing"
        try:
            size, digest = int(expected["size"]), str(expected["sha256"])
        except (KeyError, TypeError, ValueError):
            return f"its {MANIFEST_FILE} entry for {name} is unreadable"
        actual = path.stat().st_size
        if actual != size:
            return f"{name} has {actual} bytes, its manifest says {size} (truncated or replaced)"
        if _sha256(path) != digest:
            return f"{name} does not match the SHA-256 in its manifest (corrupted or replaced)"
    return None


# ------------------------------------------------------------------ reading runs
def is_run_dir(path: str | Path) -> bool:
    """Whether ``path`` is a run directory written by ``mobman-train`` (it holds a readable ``run.json``)."""
    try:
        info = json.loads((Path(path) / RUN_FILE).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(info, dict) and info.get("format") == RUN_FORMAT


def read_run_info(run_dir: str | Path) -> dict[str, Any]:
    """The contents of ``run.json``, checked for format, version and the keys every run has.

    Raises
    ------
    ValueError
        If ``run_dir`` is not a run directory, or was written by a newer
        mobman (a format version this one does not know).
    """
    if not is_run_dir(run_dir):
        raise ValueError(f"{str(run_dir)!r} is not a mobman-train run directory (no valid {RUN_FILE})")
    info = json.loads((Path(run_dir) / RUN_FILE).read_text())
    version = info.get("format_version", 1)
    if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= RUN_FORMAT_VERSION:
        raise ValueError(
            f"run {str(run_dir)!r} has {RUN_FILE} format version {version!r}; this mobman reads versions 1 to "
            f"{RUN_FORMAT_VERSION}"
        )
    for key in ("algo", "env_id"):
        if not isinstance(info.get(key), str):
            raise ValueError(f"run {str(run_dir)!r}: {RUN_FILE} has no valid {key!r} ({info.get(key)!r})")
    return info


def _legacy(run_dir: Path) -> bool:
    """Whether the run predates manifests (``run.json`` format version 1)."""
    try:
        return read_run_info(run_dir).get("format_version", 1) < 2
    except ValueError:
        return False


def checkpoint_step(folder: Path) -> int | None:
    """The step count in a checkpoint folder's name (``step_<n>``), or ``None`` for another name."""
    return RunLayout.checkpoint_step(folder.name)


@dataclass
class CheckpointChoice:
    """What :func:`find_checkpoint` found.

    Attributes
    ----------
    folder:
        The newest complete checkpoint, or ``None``.
    skipped:
        ``(folder name, reason)`` of each newer checkpoint that is not complete.
    pointer_problem:
        Why ``latest.json`` could not be followed (``None`` if it names ``folder``
        or there is no checkpoint at all).
    """

    folder: Path | None
    skipped: list[tuple[str, str]] = field(default_factory=list)
    pointer_problem: str | None = None

    @property
    def any_present(self) -> bool:
        """Whether the run has any checkpoint folder, complete or not (or a ``latest.json``)."""
        return self.folder is not None or bool(self.skipped) or self.pointer_problem is not None

    def explain(self) -> list[str]:
        """One line per fact a user resuming the run should be told (empty when all is as expected)."""
        lines = [f"checkpoint {name} skipped: {reason}" for name, reason in self.skipped]
        if self.pointer_problem is not None:
            lines.append(f"{CHECKPOINTS}/{LATEST}: {self.pointer_problem}")
        if lines and self.folder is not None:
            lines.append(f"resuming from {self.folder.name}, the newest complete checkpoint")
        return lines


def find_checkpoint(run_dir: str | Path) -> CheckpointChoice:
    """The newest complete checkpoint of a run, and every newer one skipped with why.

    Completeness is decided by each folder's manifest (see :func:`manifest_problem`),
    not by ``latest.json``, which only names the checkpoint written last.
    Nothing is unpickled.
    """
    run_dir = Path(run_dir)
    layout = RunLayout(run_dir)
    root = layout.checkpoints
    legacy = _legacy(run_dir)
    folders: list[Path] = []
    if root.is_dir():
        steps = {p: step for p in root.iterdir() if p.is_dir() and (step := checkpoint_step(p)) is not None}
        folders = sorted(steps, key=steps.__getitem__, reverse=True)
    choice = CheckpointChoice(None)
    for folder in folders:
        problem = manifest_problem(folder, CHECKPOINT_REQUIRED, legacy=legacy)
        if problem is None:
            choice.folder = folder
            break
        choice.skipped.append((folder.name, problem))
    pointer = layout.latest
    if pointer.exists():
        try:
            name = str(read_json(pointer)["checkpoint"])
        except (OSError, ValueError, KeyError, TypeError) as error:
            choice.pointer_problem = f"unreadable ({type(error).__name__}: {error}); ignored"
        else:
            if choice.folder is None or name != choice.folder.name:
                if name not in {skipped for skipped, _ in choice.skipped}:
                    choice.pointer_problem = f"names {name!r}, which is not a complete checkpoint; ignored"
    elif folders:
        choice.pointer_problem = "missing; ignored"
    return choice


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The newest complete checkpoint folder of a run, or ``None`` (see :func:`find_checkpoint`)."""
    return find_checkpoint(run_dir).folder


def model_folder(run_dir: str | Path, which: str = "last") -> Path:
    """The folder holding the model ``which`` names, checked against its manifest.

    Parameters
    ----------
    which:
        ``"last"``: the final model when training finished, else the newest
        complete checkpoint; ``"final"``, ``"best"`` (best periodic
        evaluation) or ``"checkpoint"`` (newest complete checkpoint) exactly.

    Raises
    ------
    ValueError
        If that model does not exist, or its folder does not match its
        manifest (a damaged ``final/`` is named, not silently replaced by a
        checkpoint).
    """
    run_dir = Path(run_dir)
    choices = ("last", "final", "best", "checkpoint")
    if which not in choices:
        raise ValueError(f"which must be one of {choices}, got {which!r}")
    legacy = _legacy(run_dir)
    layout = RunLayout(run_dir)

    def complete(folder: Path) -> Path | None:
        if not (folder / MODEL_FILE).is_file() and not (folder / MANIFEST_FILE).is_file():
            return None
        problem = manifest_problem(folder, legacy=legacy)
        if problem is not None:
            raise ValueError(f"run {str(run_dir)!r}: {folder.name}/ is incomplete or damaged: {problem}")
        return folder

    folder: Path | None
    if which == "last":
        folder = complete(layout.final) or latest_checkpoint(run_dir)
    elif which == "final":
        folder = complete(layout.final)
    elif which == "best":
        folder = complete(layout.best)
    else:
        folder = latest_checkpoint(run_dir)
    if folder is None:
        raise ValueError(f"run directory {str(run_dir)!r} holds no {which} model yet")
    return folder


# ------------------------------------------------------------------ spaces in plain JSON
def space_summary(space: Any) -> dict[str, Any]:
    """A plain-JSON description of a Gymnasium space: its type and shape (a ``Dict``'s per key)."""
    import gymnasium as gym

    if isinstance(space, gym.spaces.Dict):
        return {"type": "Dict", "spaces": {str(k): space_summary(v) for k, v in space.spaces.items()}}
    if isinstance(space, gym.spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n)}
    shape = getattr(space, "shape", None)
    return {"type": type(space).__name__, "shape": None if shape is None else [int(n) for n in shape]}


def describe_summary(summary: Mapping[str, Any]) -> str:
    """Text of a :func:`space_summary` for messages: ``Box(12,)``, ``Dict(observation: Box(8,), ...)``."""
    kind = summary.get("type")
    if kind == "Dict":
        parts = ", ".join(f"{k}: {describe_summary(v)}" for k, v in dict(summary.get("spaces") or {}).items())
        return f"Dict({parts})"
    if kind == "Discrete":
        return f"Discrete({summary.get('n')})"
    shape = summary.get("shape")
    return f"{kind}{tuple(shape) if shape is not None else '(?)'}"


def check_spaces(
    source: str, stored: Mapping[str, Any], observation_space: Any, action_space: Any, env_id: str | None
) -> None:
    """Refuse an env whose spaces differ from those a policy was trained on.

    Parameters
    ----------
    source:
        The run directory or file, for the message.
    stored:
        ``{"observation_space": summary, "action_space": summary}``; a
        missing entry is not checked (runs from before spaces were stored).

    Raises
    ------
    ValueError
        Naming the source, both spaces and what to change.
    """
    for key, space in (("observation_space", observation_space), ("action_space", action_space)):
        expected = stored.get(key)
        if expected is None or space is None:
            continue
        actual = space_summary(space)
        if _comparable(expected) != _comparable(actual):
            what = "observations" if key == "observation_space" else "actions"
            raise ValueError(
                f"{source!r} was trained with {what} {describe_summary(expected)}, but {env_id or 'the env'} with "
                f"these env kwargs has {describe_summary(actual)}; use the env kwargs the policy was trained with"
            )


def _comparable(summary: Mapping[str, Any]) -> Any:
    if summary.get("type") == "Dict":
        return ("Dict", sorted((k, _comparable(v)) for k, v in dict(summary.get("spaces") or {}).items()))
    if summary.get("type") == "Discrete":
        return ("Discrete", summary.get("n"))
    shape = summary.get("shape")
    return (summary.get("type"), tuple(shape) if shape is not None else None)


# ------------------------------------------------------------------ SB3 zip files
def read_zip_data(path: str | Path) -> dict[str, Any]:
    """The JSON ``data`` member of an SB3 ``.zip``, read without unpickling anything.

    Raises
    ------
    ValueError
        If ``path`` is not a zip archive or holds no readable ``data``.
    """
    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{str(path)!r} is not a zip archive (truncated, or not an SB3 model)")
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (KeyError, ValueError, OSError, zipfile.BadZipFile) as error:
        raise ValueError(f"{str(path)!r} is not an SB3 model file (no readable 'data': {error})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{str(path)!r} is not an SB3 model file ('data' is not a mapping)")
    return data


def zip_spaces(data: Mapping[str, Any]) -> dict[str, Any]:
    """Space summaries of ``Box`` spaces found in an SB3 zip's JSON ``data`` (others are left unchecked)."""
    spaces: dict[str, Any] = {}
    for key in ("observation_space", "action_space"):
        entry = data.get(key)
        if isinstance(entry, dict) and "Box'" in str(entry.get(":type:", "")) and isinstance(entry.get("_shape"), list):
            spaces[key] = {"type": "Box", "shape": [int(n) for n in entry["_shape"]]}
    return spaces


def zip_algorithm(data: Mapping[str, Any]) -> str | None:
    """The ``--algo`` name of an SB3 zip, read from its policy class's module, or ``None`` if unknown."""
    policy = data.get("policy_class")
    module = str(policy.get("__module__", "")) if isinstance(policy, dict) else ""
    by_module = {
        "stable_baselines3.sac.policies": "sac",
        "stable_baselines3.td3.policies": "td3",
        "sb3_contrib.tqc.policies": "tqc",
        "sb3_contrib.crossq.policies": "crossq",
        "sbx.sac.policies": "sac",
        "sbx.td3.policies": "td3",
        "sbx.tqc.policies": "tqc",
        "sbx.crossq.policies": "crossq",
        "sbx.ppo.policies": "ppo",
    }
    if module in by_module:
        return by_module[module]
    if module == "stable_baselines3.common.policies" and "clip_range" in data and "n_epochs" in data:
        return "ppo"
    return None


def zip_framework(data: Mapping[str, Any]) -> str:
    """``"jax"`` for an SBX zip (its policy class comes from ``sbx``), else ``"torch"``."""
    policy = data.get("policy_class")
    module = str(policy.get("__module__", "")) if isinstance(policy, dict) else ""
    return "jax" if module.split(".")[0] == "sbx" else "torch"


# ------------------------------------------------------------------ rl-zoo3 run directories
def zoo_env_name(env_id: str) -> str:
    """The folder and file name rl-zoo3 gives an env id (``mobman/Reach3R-v0`` -> ``mobman-Reach3R-v0``)."""
    return env_id.replace(":", "-").replace("/", "-")


def zoo_env_folder(path: str | Path) -> Path | None:
    """In an rl-zoo3 run directory (``logs/<algo>/<env name>_<n>``), its ``<env name>`` folder, else ``None``.

    rl-zoo3 saves the final model as ``<env name>.zip`` beside a folder
    ``<env name>/`` holding ``config.yml``, ``args.yml`` and, for normalised
    runs, ``vecnormalize.pkl``.
    """
    path = Path(path)
    if not path.is_dir():
        return None
    for folder in sorted(p for p in path.iterdir() if p.is_dir()):
        if (folder / "config.yml").is_file() or (folder / "args.yml").is_file():
            return folder
    return None


class _ZooLoader(yaml.SafeLoader):
    """A safe YAML loader that also reads the ``OrderedDict`` tag rl-zoo3 writes (as a plain dict)."""


def _ordered_dict(loader, node):
    (pairs,) = loader.construct_sequence(node, deep=True)
    return {str(key): value for key, value in pairs}


_ZooLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict)


def read_zoo_yaml(path: str | Path) -> dict[str, Any] | None:
    """``config.yml`` / ``args.yml`` of an rl-zoo3 run, read safely; ``None`` if it is missing or unreadable."""
    try:
        content = yaml.load(Path(path).read_text(), Loader=_ZooLoader)  # noqa: S506 - a SafeLoader subclass
    except (OSError, yaml.YAMLError, ValueError, TypeError):
        return None
    return content if isinstance(content, dict) else None


def saved_model_files(kind: str, path: str | Path) -> list[Path]:
    """The files a saved policy of ``kind`` (:func:`saved_policy_kind`) at ``path`` loads by default.

    A run directory's model folder of ``which="last"`` (its ``model.zip`` and
    ``vecnormalize.pkl``), an rl-zoo3 run's final zip and statistics, or the
    zip itself.  Nothing is unpickled.

    Raises
    ------
    ValueError
        If ``path`` holds no such model.
    """
    path = Path(path)
    if kind == "sb3":
        folder = model_folder(path, "last")
        candidates = [folder / MODEL_FILE, folder / VECNORMALIZE_FILE]
    elif kind == "rl-zoo3":
        params = zoo_env_folder(path)
        if params is None:
            raise ValueError(f"{str(path)!r} is not an rl-zoo3 run directory")
        candidates = [path / f"{params.name}.zip", params / VECNORMALIZE_FILE]
    elif kind == "sb3-zip":
        candidates = [path]
    else:
        raise ValueError(f"kind must be 'sb3', 'rl-zoo3' or 'sb3-zip', got {kind!r}")
    if not candidates[0].is_file():
        raise ValueError(f"{str(path)!r} has no {candidates[0].name}")
    return [file for file in candidates if file.is_file()]


def saved_model_fingerprint(kind: str, path: str | Path) -> str:
    """A digest of the files :func:`saved_model_files` names (their names and SHA-256): it changes when the model does.

    Results of a saved policy carry it (:class:`mobman.eval.policies.PolicySpec`),
    so scores of a run that has since been retrained or resumed are not taken
    for the new model's.
    """
    digest = hashlib.sha256()
    for file in saved_model_files(kind, path):
        digest.update(f"{file.name}:{_sha256(file)};".encode())
    return digest.hexdigest()[:16]


def saved_policy_kind(path: str | Path) -> str | None:
    """What ``path`` holds: ``"sb3"`` (a mobman-train run), ``"rl-zoo3"``, ``"sb3-zip"`` or ``None``."""
    path = Path(path)
    if path.is_file() and path.suffix == ".zip":
        return "sb3-zip"
    if is_run_dir(path):
        return "sb3"
    if zoo_env_folder(path) is not None:
        return "rl-zoo3"
    return None


class TrainedPolicy:
    """A trained SB3 model that takes raw env observations.

    ``predict`` applies the run's stored ``VecNormalize`` observation
    statistics (if it used them) before calling the model, so it fits the
    :class:`~stable_baselines3.common.type_aliases.PolicyPredictor` protocol
    on the env's own observations.

    .. note:: ``deterministic`` defaults to ``True`` here (SB3's default is
       ``False``): this object exists to score finished runs.

    With ``sample_actions=True`` every action is drawn from the policy's
    Gaussian whatever ``deterministic`` says, with noise from one generator
    per episode seeded from the episode's first observation
    (:mod:`mobman.training.sampling`): an episode replays identically in any
    worker and in any order, a batch draws row by row what each episode
    draws alone, and neither the caller's torch stream nor the model's JAX
    key is touched.  The returned ``state`` holds each row's episode id;
    pass it back (as SB3's ``predict`` loop does) so that a batch may be cut
    to its running rows.

    :meth:`take_batches` lets the evaluation harness step its mode as a
    batch of envs (``predicts_batches``; see
    :func:`mobman.eval.policies.predicts_batches` for what that changes).

    Attributes
    ----------
    model:
        The SB3 algorithm.
    obs_normalizer:
        The ``VecNormalize`` whose statistics are applied (``None`` if the run used none).
    sample_actions:
        Whether actions are sampled (seeded per episode) instead of the distribution's mode.
    appends_goal_features:
        ``(n, path)`` when the run trained with ``goal_features=True`` and acts
        on an env without them: ``predict`` appends the five entries to each
        observation (:func:`mobman.envs.batched.append_goal_features`), so it
        takes the env's own observations; ``None`` otherwise.
    observation_space:
        The space of the observations ``predict`` takes (the env's).
    algo, env_id, env_kwargs, run_dir, framework:
        From the run's ``run.json``.
    """

    def __init__(
        self,
        model,
        obs_normalizer,
        info: dict[str, Any],
        run_dir: Path,
        sample_actions: bool = False,
        appends_goal_features: tuple[int, bool] | None = None,
        observation_space: Any = None,
    ) -> None:
        self.model = model
        self.obs_normalizer = obs_normalizer
        self.sample_actions = check_flag("sample_actions", sample_actions)
        if self.sample_actions:
            check_samplable(model, str(run_dir))
        self.algo = str(info["algo"])
        self.env_id = str(info["env_id"])
        self.env_kwargs = dict(info.get("env_kwargs") or {})
        self.framework = str(info.get("framework") or "torch")
        self.run_dir = run_dir
        self.appends_goal_features = appends_goal_features
        self.observation_space = model.observation_space if observation_space is None else observation_space
        self.action_space = model.action_space
        self._noise = EpisodeNoise()
        self.predicts_batches = False

    def take_batches(self) -> None:
        """Let the harness step this policy as a batch (``predicts_batches``).

        A JAX policy then pads each batch to the next power of two rows
        (at least :data:`mobman.training.sampling.PAD_ROWS`), so that a batch whose running rows
        shrink compiles its forward pass a few times instead of once per size.
        """
        self.predicts_batches = True

    def normalize_obs(self, observation):
        """``observation`` as the model saw it in training (the goal features appended, where it read them)."""
        if self.appends_goal_features is not None:
            from mobman.envs.batched import append_goal_features

            observation = append_goal_features(observation, *self.appends_goal_features)
        if self.obs_normalizer is None or not self.obs_normalizer.norm_obs:
            return observation
        return self.obs_normalizer.normalize_obs(observation)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """Actions for one observation or a batch, as :meth:`BaseAlgorithm.predict`."""
        if self.sample_actions:
            return self._sampled(observation, state, episode_start)
        observation = self.normalize_obs(observation)
        rows = None  # a JAX batch's own rows, before padding
        if self.predicts_batches and self.framework == "jax" and np.ndim(observation) == 2:
            rows = len(observation)
            observation = pad_batch(observation, padded_rows(rows))
        action, state = self.model.predict(
            observation, state=state, episode_start=episode_start, deterministic=deterministic
        )
        return (action, state) if rows is None else (action[:rows], state)

    def _sampled(self, observation, state, episode_start):
        """Draws of the policy's Gaussian, one generator per episode (:mod:`mobman.training.sampling`)."""
        single = not is_batch(observation, self.observation_space)
        batch = _as_batch(observation) if single else observation
        rows = len(next(iter(batch.values()))) if isinstance(batch, Mapping) else len(batch)
        noise, ids = self._noise.draw(batch, rows, int(np.prod(self.action_space.shape)), state, episode_start)
        actions = sampled_actions(self.model, self.normalize_obs(batch), noise, self.framework)
        return (actions[0] if single else actions), ids

    def __repr__(self) -> str:
        sampled = ", sample_actions=True" if self.sample_actions else ""
        return f"TrainedPolicy(algo={self.algo!r}, env_id={self.env_id!r}, run_dir={str(self.run_dir)!r}{sampled})"


def is_batch(observation, space) -> bool:
    """Whether ``observation`` is a batch of ``space``'s observations (one more leading axis)."""
    from gymnasium import spaces

    if isinstance(observation, Mapping) and isinstance(space, spaces.Dict):
        key = next(iter(space.spaces))
        return np.ndim(observation[key]) == len(space.spaces[key].shape or ()) + 1
    return np.ndim(observation) == len(getattr(space, "shape", None) or ()) + 1


def _as_batch(observation):
    """One observation as a batch of one row (a dict's entries each)."""
    if isinstance(observation, Mapping):
        return {key: np.asarray(value)[None] for key, value in observation.items()}
    return np.asarray(observation)[None]


def _check_sample_actions(algorithm, source: str, sample_actions: bool) -> None:
    if sample_actions and not algorithm.stochastic_policy:
        raise ValueError(
            f"{source!r} is {algorithm.name}, whose policy is deterministic: sampled actions would be its actions"
        )


def _env_spaces(env: Any) -> tuple[Any, Any]:
    if env is None:
        return None, None
    return getattr(env, "observation_space", None), getattr(env, "action_space", None)


def _no_schedule(progress_remaining: float) -> float:
    """The schedule a model loaded for prediction gets in place of its training schedules."""
    return 0.0


def _load_model_and_normalizer(
    algorithm, model_path: Path, vecnormalize_path: Path | None, source: str, env: Any, env_id: str
):
    """Load an SB3 model (and its VecNormalize statistics) and check its spaces against ``env``'s."""
    from stable_baselines3.common.vec_env import VecNormalize

    # Prediction needs no schedules (rl-zoo3 pickles its own, which would need rl_zoo3 installed) and no
    # replay buffer (HER's cannot even be built without an env).
    custom_objects: dict[str, Any] = {
        "learning_rate": 0.0,
        "lr_schedule": _no_schedule,
        "clip_range": _no_schedule,
        "clip_range_vf": None,
    }
    if algorithm.off_policy:
        custom_objects.update({"replay_buffer_class": None, "replay_buffer_kwargs": {}, "buffer_size": 1})
    model = algorithm.cls.load(model_path, device="cpu", custom_objects=custom_objects)
    if algorithm.framework == "jax" and not hasattr(model.policy, "actor_state"):
        raise ValueError(f"{source!r} holds no SBX policy, yet it is recorded as a jax model")
    observation_space, action_space = _env_spaces(env)
    trained = {"observation_space": space_summary(model.observation_space)}
    trained["action_space"] = space_summary(model.action_space)
    check_spaces(source, trained, observation_space, action_space, env_id)
    normalizer = None
    if vecnormalize_path is not None and vecnormalize_path.is_file():
        import pickle

        with open(vecnormalize_path, "rb") as file:
            normalizer = pickle.load(file)
        if not isinstance(normalizer, VecNormalize):
            raise ValueError(f"{str(vecnormalize_path)!r} does not hold VecNormalize statistics")
        normalizer.training = False
    return model, normalizer


def load_policy(
    run_dir: str | Path, env_id: str, which: str = "last", sample_actions: bool = False, env: Any = None
) -> TrainedPolicy:
    """Load the policy of a ``mobman-train`` run directory for ``env_id``.

    .. warning:: A run directory is code: ``model.zip`` and
       ``vecnormalize.pkl`` are pickles (as SB3's zip files and torch's
       checkpoints are), and unpickling runs whatever they say.  Everything
       that can be checked is checked first, from plain JSON: ``run.json``'s
       format, the model folder's manifest (sizes and SHA-256 of its files),
       the env id and the observation and action spaces stored in
       ``run.json``.  These checks catch corrupted or mismatched runs, not
       malicious ones: only load runs you trust.

    Parameters
    ----------
    run_dir:
        A directory written by ``mobman-train``.
    env_id:
        The env the caller will run the policy on; it must be the one the run was trained for.
    which:
        See :func:`model_folder` (default: the final model, else the newest complete checkpoint).
    sample_actions:
        Draw actions from the policy's distribution, seeded per episode (see :class:`TrainedPolicy`).
    env:
        The env the policy will act in (anything with ``observation_space`` and
        ``action_space``); its spaces must be the run's.  Runs written before
        spaces were stored in ``run.json`` are checked after loading instead.
        A run trained with ``goal_features=True`` also acts on the same env
        without them: the policy then appends them to each observation
        (:func:`goal_features_to_append`).

    Returns
    -------
    TrainedPolicy
        Its ``predict(obs)`` accepts raw env observations.

    Raises
    ------
    ValueError
        If ``run_dir`` is no run directory or holds no complete model, the
        run was trained for another env id, or the env's spaces differ from
        the run's (both are named).
    """
    from mobman.training.algorithms import get_algorithm

    sample_actions = check_flag("sample_actions", sample_actions)
    run_dir = Path(run_dir)
    info = read_run_info(run_dir)
    if info.get("env_id") != env_id:
        raise ValueError(f"run {str(run_dir)!r} was trained for {info.get('env_id')!r}, not for {env_id!r}")
    folder = model_folder(run_dir, which)
    algorithm = get_algorithm(info["algo"], str(info.get("framework") or "torch"))
    _check_sample_actions(algorithm, f"run {run_dir}", sample_actions)
    appends = goal_features_to_append(info, env)
    spaces = _env_spaces(env) if appends is None else (_with_goal_features(env.observation_space), env.action_space)
    check_spaces(f"run {run_dir}", info, *spaces, env_id)
    model, normalizer = _load_model_and_normalizer(
        algorithm, folder / MODEL_FILE, folder / VECNORMALIZE_FILE, f"run {run_dir}", _Spaces(*spaces), env_id
    )
    return TrainedPolicy(
        model,
        normalizer,
        info,
        run_dir,
        sample_actions=sample_actions,
        appends_goal_features=appends,
        observation_space=None if appends is None else env.observation_space,
    )


def goal_features_to_append(info: Mapping[str, Any], env: Any) -> tuple[int, bool] | None:
    """``(n, path)`` when a run trained with ``goal_features=True`` is to act on ``env``, which writes none.

    The goal features are a function of the rest of the observation
    (:func:`mobman.envs.batched.append_goal_features`), so such a run acts on
    the flat observations of the same env without them: the evaluation
    harness scores it on the suite beside the policies that read none.
    ``None`` for every other case (the spaces are then checked as they are).
    """
    if env is None or (info.get("env_kwargs") or {}).get("goal_features") is not True:
        return None
    unwrapped = getattr(env, "unwrapped", env)
    robot = getattr(unwrapped, "robot", None)
    if robot is None or getattr(unwrapped, "goal_features", True) or getattr(unwrapped, "goal_conditioned", True):
        return None
    return int(robot.n), bool(getattr(unwrapped, "path_following", False))


def _with_goal_features(space: Any) -> Any:
    """A Box of ``space``'s dtype five entries longer (only its type and shape are compared)."""
    from gymnasium import spaces

    from mobman.envs.observation import GOAL_FEATURE_FIELDS

    extra = sum(width for _, width in GOAL_FEATURE_FIELDS if width is not None)
    return spaces.Box(-np.inf, np.inf, (space.shape[0] + extra,), space.dtype)


@dataclass(frozen=True)
class _Spaces:
    """The two spaces a model's are checked against."""

    observation_space: Any
    action_space: Any


def load_zip_policy(
    path: str | Path,
    env_id: str,
    sample_actions: bool = False,
    env: Any = None,
    vecnormalize: str | Path | None = None,
    algo: str | None = None,
) -> TrainedPolicy:
    """Load a bare SB3 ``.zip`` (``model.save(...)``) as a policy for ``env_id``.

    The algorithm is read from the zip's JSON ``data`` (its policy class),
    else taken from ``algo``; the spaces recorded there in plain JSON are
    checked against ``env``'s before the model is unpickled.  A zip carries
    no env id, so only the spaces tie it to the env.

    .. warning:: An SB3 zip is code (its ``data`` holds pickles): only load files you trust.

    Raises
    ------
    ValueError
        If the file is no SB3 model, its algorithm cannot be told, or its spaces differ from the env's.
    """
    from mobman.training.algorithms import get_algorithm

    sample_actions = check_flag("sample_actions", sample_actions)
    path = Path(path)
    data = read_zip_data(path)
    name = zip_algorithm(data) or algo
    if name is None:
        raise ValueError(
            f"cannot tell which algorithm saved {str(path)!r} (its policy class is none of PPO, SAC, TD3, TQC)"
        )
    framework = zip_framework(data)
    algorithm = get_algorithm(name, framework)
    source = f"model {path}"
    _check_sample_actions(algorithm, source, sample_actions)
    check_spaces(source, zip_spaces(data), *_env_spaces(env), env_id)
    vecnormalize_path = Path(vecnormalize) if vecnormalize is not None else None
    model, normalizer = _load_model_and_normalizer(algorithm, path, vecnormalize_path, source, env, env_id)
    info = {"algo": algorithm.name, "env_id": env_id, "env_kwargs": {}, "framework": framework}
    return TrainedPolicy(model, normalizer, info, path, sample_actions=sample_actions)


def load_zoo_policy(
    run_dir: str | Path, env_id: str, which: str = "last", sample_actions: bool = False, env: Any = None
) -> TrainedPolicy:
    """Load an rl-zoo3 run directory (``logs/<algo>/<env name>_<n>``) as a policy for ``env_id``.

    The final model ``<env name>.zip`` (``which="best"``: ``best_model.zip``)
    is used with ``<env name>/vecnormalize.pkl`` where the run was
    normalised.  The env id is checked against ``args.yml`` (read with a safe
    YAML loader) or the folder's name, the algorithm is read from the zip, else
    from ``args.yml`` or the parent folder's name (``logs/<algo>/``), and the
    spaces as for :func:`load_zip_policy`.

    .. warning:: An rl-zoo3 run is code (pickles): only load runs you trust.

    Raises
    ------
    ValueError
        If the layout is not rl-zoo3's, the run was trained on another env, or the spaces differ.
    """
    run_dir = Path(run_dir)
    params = zoo_env_folder(run_dir)
    if params is None:
        raise ValueError(f"{str(run_dir)!r} is not an rl-zoo3 run directory (no <env>/config.yml or args.yml)")
    args = read_zoo_yaml(params / "args.yml") or {}
    trained_env = args.get("env")
    if isinstance(trained_env, str):
        if trained_env != env_id:
            raise ValueError(f"rl-zoo3 run {str(run_dir)!r} was trained for {trained_env!r}, not for {env_id!r}")
    elif params.name != zoo_env_name(env_id):
        raise ValueError(f"rl-zoo3 run {str(run_dir)!r} was trained for {params.name!r}, not for {env_id!r}")
    choices = {"last": f"{params.name}.zip", "final": f"{params.name}.zip", "best": "best_model.zip"}
    if which not in choices:
        raise ValueError(f"which must be one of {tuple(choices)} for an rl-zoo3 run, got {which!r}")
    model_path = run_dir / choices[which]
    if not model_path.is_file():
        raise ValueError(f"rl-zoo3 run {str(run_dir)!r} has no {model_path.name}")
    algo = args.get("algo") if isinstance(args.get("algo"), str) else run_dir.parent.name
    policy = load_zip_policy(
        model_path, env_id, sample_actions, env, vecnormalize=params / VECNORMALIZE_FILE, algo=str(algo).lower()
    )
    env_kwargs = args.get("env_kwargs")
    policy.env_kwargs = dict(env_kwargs) if isinstance(env_kwargs, dict) else {}
    policy.run_dir = run_dir
    return policy
