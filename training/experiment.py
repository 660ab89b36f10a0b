"""The experiment manager: one training run from resolved hyper-parameters to a complete run directory.

:func:`start_run` checks every input, writes the run directory's identity
files and trains; :func:`resume_run` continues a run from its newest
checkpoint with the timestep counter, the schedules, the replay buffer, the
RNG states and the TensorBoard run carried on.  The CLI in
:mod:`mobman.training.cli` is a thin layer over these two.  A run's
framework (``torch`` or ``jax``, see :mod:`mobman.training.algorithms`) only
chooses the algorithm class: envs, callbacks, checkpoints and the run
directory are the same for both.
"""

from __future__ import annotations

import contextlib
import json
import math
import shlex
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import yaml
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from mobman.eval.machine import available_cores
from mobman.eval.machine import package_versions as package_versions_of
from mobman.eval.storage import LOCK_FILE, atomic_write_text, exclusive_lock, write_json
from mobman.training import checkpoint, runs
from mobman.training.algorithms import DEFAULT_FRAMEWORK, Algorithm, check_framework, get_algorithm, jax_settings
from mobman.training.callbacks import CheckpointEveryCallback, ConstraintStatsCallback, RunEvalCallback
from mobman.training.environment import (
    EVAL_SEED_OFFSET,
    VEC_ENVS,
    check_env_id,
    check_env_kwargs,
    default_vec_env,
    make_vec_env,
)
from mobman.training.hyperparams import (
    LITERAL_KEYS,
    NOISE_TYPES,
    SCHEDULE_KEYS,
    load_hyperparams,
    normalize_kwargs,
    parse_literal,
    parse_schedule,
    to_int,
)
from mobman.training.lagrangian import LagrangianPenalty, find_lagrangian
from mobman.training.lagrangian import check_settings as check_lagrangian

#: Packages whose versions every run records.
RECORDED_PACKAGES = ("mobman", "stable-baselines3", "sb3-contrib", "torch", "gymnasium", "numpy", "pymunk", "pyyaml")

#: Packages a ``jax`` run records as well.
JAX_PACKAGES = ("sbx-rl", "jax", "jaxlib", "flax", "optax")

#: HER settings used by ``--algo her`` when the YAML entry names none.
DEFAULT_HER_KWARGS = {"goal_selection_strategy": "future", "n_sampled_goal": 4}


@dataclass
class LagrangianSettings:
    """Options of :class:`~mobman.training.lagrangian.LagrangianPenalty` (see there)."""

    budget: float
    multiplier_lr: float = 0.05
    initial_multiplier: float = 0.0
    max_multiplier: float = 100.0
    update_interval: int = 2048


@dataclass
class RunSettings:
    """Everything that defines a run besides the hyper-parameter file.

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
        Keyword arguments of ``gym.make`` (reward penalties, backend, ...).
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


@dataclass
class Options:
    """How a run is executed, which does not change its result."""

    progress_bar: bool = True
    verbose: int = 1
    #: Torch threads; 0 means every available core.  One thread by default:
    #: the small networks of these runs train faster on one thread than on
    #: several competing with the envs for few cores.
    torch_threads: int = 1
    log_interval: int | None = None
    command: str = ""
    args: dict[str, Any] = field(default_factory=dict)
    #: More SB3 callbacks (e.g. one that stops training at a success rate), called after the run's statistics
    #: and evaluation and before its checkpoints; not stored in the run directory, so a resume has them only if
    #: given again.
    callbacks: list[Any] = field(default_factory=list)


def package_versions(framework: str = DEFAULT_FRAMEWORK) -> dict[str, str]:
    """Python, platform and :data:`RECORDED_PACKAGES` versions (``"not installed"`` where missing).

    A ``jax`` run adds :data:`JAX_PACKAGES`.
    """
    packages = RECORDED_PACKAGES + (JAX_PACKAGES if framework == "jax" else ())
    return {
        name: "not installed" if version is None else version for name, version in package_versions_of(packages).items()
    }


def _check_positive_int(value: Any, name: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


# ------------------------------------------------------------------ hyper-parameters
@dataclass
class Resolved:
    """Hyper-parameters turned into what SB3 takes."""

    config: dict[str, Any]
    policy: Any
    n_envs: int
    n_timesteps: int
    normalize: dict[str, Any] | None
    model_kwargs: dict[str, Any]


def resolve_hyperparams(
    algorithm: Algorithm, config: dict[str, Any], env_id: str, env_kwargs: dict[str, Any] | None = None
) -> Resolved:
    """Turn a YAML-level entry (already checked for unknown keys) into SB3 arguments.

    One env is built (with ``env_kwargs``) to see whether its observations are a ``Dict``.

    Raises
    ------
    ValueError
        On a value that cannot be used (bad schedule, literal, noise type, missing ``n_timesteps``, ...).
    """
    entry = dict(config)
    if "n_timesteps" not in entry:
        raise ValueError(f"no timestep count: give --timesteps or n_timesteps in the entry for {env_id!r}")
    n_timesteps = to_int(entry.pop("n_timesteps"), "n_timesteps")
    n_envs = to_int(entry.pop("n_envs", 1), "n_envs")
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


def is_goal_conditioned(env_id: str, env_kwargs: dict[str, Any] | None = None) -> bool:
    """Whether the env's observations are a ``Dict`` with ``desired_goal`` (the case HER needs)."""
    check_env_id(env_id)
    env = gym.make(env_id, **dict(env_kwargs or {}))
    try:
        space = env.observation_space
        return isinstance(space, gym.spaces.Dict) and "desired_goal" in space.spaces
    finally:
        env.close()


def _action_noise(spec: tuple[str, float], venv: VecEnv):
    noise_type, std = spec
    shape = venv.action_space.shape
    assert shape is not None, "action noise is drawn for Box actions"
    size = int(np.prod(shape))
    cls = NormalActionNoise if noise_type == "normal" else OrnsteinUhlenbeckActionNoise
    return cls(mean=np.zeros(size), sigma=std * np.ones(size))


# ------------------------------------------------------------------ the run
class Experiment:
    """One run directory and the objects that train it.

    Use :func:`start_run`, :func:`prepare_run`, :func:`open_run` or
    :func:`resume_run` rather than the constructor.  From
    :func:`prepare_run` / :func:`open_run` until :meth:`train` returns (or
    :meth:`close`), the experiment holds the run directory's exclusive lock,
    so no second process trains the same run.

    Attributes
    ----------
    resume:
        Whether :meth:`train` continues the run from :attr:`checkpoint_folder`
        (``None``: from step 0) rather than starting it.
    notes:
        Messages for the user about how the run was opened (checkpoints
        skipped and why, a failed run taken up again).
    stopped_at:
        After an interruption: the checkpoint written when it stopped, or
        ``None`` when it stopped at once (the previous checkpoint stands).
    """

    def __init__(
        self,
        run_dir: Path,
        info: dict[str, Any],
        config: dict[str, Any],
        options: Options,
        resume: bool = False,
        checkpoint_folder: Path | None = None,
        notes: list[str] | None = None,
        lock: contextlib.ExitStack | None = None,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.info = info
        self.config = config
        self.options = options
        self.resume = resume
        self.checkpoint_folder = checkpoint_folder
        self.notes = list(notes or [])
        self.stopped_at: Path | None = None
        self._lock = lock if lock is not None else contextlib.ExitStack()
        self._pending_config = False
        self.model = None
        try:
            self.algorithm = get_algorithm(info["algo"], run_framework(info))
            self.algorithm.cls  # noqa: B018 - a missing framework is refused here, before the run is touched
            self.resolved = resolve_hyperparams(self.algorithm, config, info["env_id"], info["env_kwargs"])
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Release the run directory's lock (done by :meth:`train` when it returns or raises)."""
        self._lock.close()

    # ------------------------------------------------------------ envs
    def _lagrangian_settings(self) -> LagrangianSettings | None:
        settings = self.info.get("lagrangian")
        return LagrangianSettings(**settings) if settings else None

    def _train_env(self, seed: int | None) -> VecEnv:
        info = self.info
        subprocess = info["vec_env"] == "subproc"
        with _sigint_ignored() if subprocess else contextlib.nullcontext():
            venv = make_vec_env(info["env_id"], self.resolved.n_envs, info["env_kwargs"], seed, vec_env=info["vec_env"])
        settings = self._lagrangian_settings()
        if settings is not None:
            venv = LagrangianPenalty(venv, **asdict(settings))
        return venv

    def _eval_env(self) -> VecEnv:
        info = self.info
        venv = make_vec_env(info["env_id"], 1, info["env_kwargs"], info["seed"] + EVAL_SEED_OFFSET, vec_env="dummy")
        if self.resolved.normalize is not None:
            venv = VecNormalize(venv, **{**self.resolved.normalize, "training": False, "norm_reward": False})
        return venv

    # ------------------------------------------------------------ model
    def _new_model(self):
        info = self.info
        set_random_seed(info["seed"])
        venv = self._train_env(info["seed"])
        if self.resolved.normalize is not None:
            venv = VecNormalize(venv, **self.resolved.normalize)
        kwargs = dict(self.resolved.model_kwargs)
        if "action_noise" in kwargs:
            kwargs["action_noise"] = _action_noise(kwargs["action_noise"], venv)
        try:
            model = self.algorithm.cls(
                self.resolved.policy,
                venv,
                seed=info["seed"],
                verbose=self.options.verbose,
                device="cpu",
                tensorboard_log=str(self.run_dir / runs.TENSORBOARD),
                **kwargs,
            )
        except (TypeError, ValueError, AssertionError, KeyError) as error:
            venv.close()
            raise ValueError(f"{self.algorithm.cls.__name__} refuses these hyper-parameters: {error}") from None
        return model

    def _restored_model(self, folder: Path, state: dict[str, Any]):
        venv = self._train_env(seed=None)
        lagrangian = find_lagrangian(venv)
        if lagrangian is not None and "lagrangian" in state:
            lagrangian.load_state_dict(state["lagrangian"])
        normalized = checkpoint.load_vec_normalize(folder, venv)
        venv = normalized if normalized is not None else venv
        model = self.algorithm.cls.load(
            folder / runs.MODEL_FILE,
            env=venv,
            device="cpu",
            tensorboard_log=str(self.run_dir / runs.TENSORBOARD),
            verbose=self.options.verbose,
        )
        checkpoint.load_replay_buffer(folder, model)
        loaded = model.get_env()
        assert loaded is not None, "load was given the env"
        checkpoint.restore_rng_states(checkpoint.load_rng_states(folder), loaded, model)
        return model

    # ------------------------------------------------------------ training
    def train(self, resume: bool | None = None) -> Any:
        """Train to ``info["n_timesteps"]`` steps and return the model.

        ``resume`` (default: :attr:`resume`) continues from
        :attr:`checkpoint_folder`, the newest complete checkpoint found when
        the run was opened.  Any exception once the run directory exists marks
        the run ``failed`` in ``run.json`` (with the error), so the same
        command can take it up again; a hyper-parameter value the algorithm
        refuses when a new run is built removes the new run instead.

        SIGINT (Ctrl-C) while training does not stop at once: the rollout in
        progress and its update finish, a checkpoint is written at the next
        rollout start, the run is marked ``interrupted`` and
        :class:`KeyboardInterrupt` is raised, so ``--resume`` continues
        exactly where it stopped.  A second SIGINT stops at once, without a
        checkpoint (the previous one stands).  Env worker processes
        (``vec_env="subproc"``) ignore SIGINT, so they outlive the first one.
        """
        resume = bool(resume) or self.resume
        try:
            return self._train(resume)
        except KeyboardInterrupt:
            raise
        except BaseException as error:
            if (self.run_dir / runs.RUN_FILE).exists():
                self._update_info(status="failed", error=f"{type(error).__name__}: {error}")
            raise
        finally:
            self.close()

    def _train(self, resume: bool) -> Any:
        threads = self.options.torch_threads
        torch.set_num_threads(available_cores() if threads == 0 else threads)
        if resume:
            if self._pending_config:
                atomic_write_text(self.run_dir / "config.yml", yaml.safe_dump(_yaml_ready(self.config), sort_keys=True))
            _append_command(self.run_dir, self.options.command)
        folder = self.checkpoint_folder if resume else None
        state: dict[str, Any] = {}
        if folder is not None:
            state = runs.read_json(folder / runs.STATE_FILE)
            model = self._restored_model(folder, state)
        else:
            try:
                model = self._new_model()
            except ValueError:
                if not resume:
                    self._discard_new_run()
                raise
        self.model = model
        total = int(self.info["n_timesteps"])
        remaining = total - model.num_timesteps
        providers: dict[str, Any] = {}
        lagrangian = find_lagrangian(model.get_env())
        if lagrangian is not None:
            providers["lagrangian"] = lagrangian
        callbacks: list = [ConstraintStatsCallback()]
        if self.info["eval_freq"] > 0:
            evaluation = RunEvalCallback(
                self._eval_env(),
                self.run_dir,
                eval_freq=max(1, self.info["eval_freq"] // self.resolved.n_envs),
                n_eval_episodes=self.info["eval_episodes"],
                verbose=self.options.verbose,
            )
            if "evaluation" in state:
                evaluation.load_state_dict(state["evaluation"])
            providers["evaluation"] = evaluation
            callbacks.append(evaluation)
        callbacks.extend(self.options.callbacks)
        saver = CheckpointEveryCallback(self.run_dir, self.info["save_freq"], providers, verbose=self.options.verbose)
        callbacks.append(saver)
        self.info.pop("error", None)
        self._update_info(status="running", num_timesteps=int(model.num_timesteps))
        learn_kwargs: dict[str, Any] = {}
        if self.options.log_interval is not None:
            learn_kwargs["log_interval"] = self.options.log_interval
        started = time.perf_counter()
        steps_before = model.num_timesteps
        try:
            with _stop_at_rollout_start_on_sigint(saver):
                if remaining > 0:
                    model.learn(
                        total_timesteps=remaining,
                        callback=CallbackList(callbacks),
                        tb_log_name=self.algorithm.cls.__name__,
                        reset_num_timesteps=folder is None,
                        progress_bar=self.options.progress_bar,
                        **learn_kwargs,
                    )
        except KeyboardInterrupt:
            # A second SIGINT mid-rollout: the model is ahead of any consistent state, so nothing is saved.
            self._update_info(status="interrupted", num_timesteps=_checkpoint_steps(self.run_dir))
            _close(model, callbacks)
            raise
        except BaseException:
            _close(model, callbacks)
            raise
        if saver.stopped:
            self.stopped_at = runs.latest_checkpoint(self.run_dir)
            self._update_info(status="interrupted", num_timesteps=_checkpoint_steps(self.run_dir))
            _close(model, callbacks)
            raise KeyboardInterrupt
        elapsed = time.perf_counter() - started
        saver.save()
        final = self.run_dir / runs.FINAL
        checkpoint.save_model_files(final, model)
        self._update_info(
            status="finished",
            num_timesteps=int(model.num_timesteps),
            last_session_steps_per_second=(model.num_timesteps - steps_before) / elapsed if elapsed > 0 else None,
        )
        _close(model, callbacks)
        return model

    def _discard_new_run(self) -> None:
        """Remove the identity files of a run that could not even start, so the same command can be retried."""
        self._discard_files(self.run_dir, self._lock)

    @staticmethod
    def _discard_files(run_dir: Path, lock: contextlib.ExitStack) -> None:
        lock.close()
        for name in (runs.RUN_FILE, "config.yml", "args.yml", "versions.yml", "command.txt", LOCK_FILE):
            (run_dir / name).unlink(missing_ok=True)
        try:
            run_dir.rmdir()
        except OSError:
            pass

    def _update_info(self, **changes: Any) -> None:
        self.info.update(changes)
        self.info["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        write_json(self.run_dir / runs.RUN_FILE, self.info)


def _checkpoint_steps(run_dir: Path) -> int:
    """Steps of the newest complete checkpoint (0 without one): what a resume starts from."""
    folder = runs.latest_checkpoint(run_dir)
    if folder is None:
        return 0
    return int(runs.read_json(folder / runs.STATE_FILE)["num_timesteps"])


@contextlib.contextmanager
def _stop_at_rollout_start_on_sigint(saver: CheckpointEveryCallback):
    """While training: the first SIGINT asks ``saver`` to stop at the next rollout start, a second stops at once.

    Signal handlers can only be set from the main thread; elsewhere SIGINT keeps its default behaviour.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_sigint(signum, frame) -> None:
        if saver.stop_requested:
            raise KeyboardInterrupt
        saver.request_stop()
        print(
            "SIGINT: finishing this rollout, then saving a checkpoint and stopping (SIGINT again: stop now, "
            "without a checkpoint)",
            file=sys.stderr,
            flush=True,
        )

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def _sigint_ignored():
    """Ignore SIGINT while env worker processes are started, so that they inherit it and outlive a Ctrl-C.

    The training process decides when to stop (see :meth:`Experiment.train`) and closes its workers itself.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _close(model, callbacks) -> None:
    for callback in callbacks:
        eval_env = getattr(callback, "eval_env", None)
        if eval_env is not None:
            eval_env.close()
    env = model.get_env()
    if env is not None:
        env.close()


def run_framework(info: dict[str, Any]) -> str:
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


def _lock_run(run_dir: Path) -> contextlib.ExitStack:
    """The run directory's exclusive lock, held by the returned stack until it is closed.

    Raises
    ------
    FolderLockedError
        If another process holds it (the message names the run and the holder).
    """
    stack = contextlib.ExitStack()
    stack.enter_context(exclusive_lock(run_dir, "run directory"))
    return stack


def _probe_lock(run_dir: Path) -> None:
    """Refuse at once if another process trains the run in ``run_dir``."""
    with exclusive_lock(run_dir, "run directory"):
        pass


def _check_output_dir(run_dir: Path, info: dict[str, Any], config: dict[str, Any]) -> bool:
    """Whether ``run_dir`` holds a failed run with exactly these settings, to take up again.

    ``False`` for a missing or empty directory; any other content is refused.
    """
    if runs.is_run_dir(run_dir):
        _probe_lock(run_dir)
        old = runs.read_run_info(run_dir)
        if old.get("status") == "failed":
            try:
                old_config = yaml.safe_load((run_dir / "config.yml").read_text())
            except (OSError, yaml.YAMLError):
                old_config = None
            old = {**old, "framework": run_framework(old)}  # runs from before frameworks existed are torch runs
            differing = [key for key in IDENTITY_KEYS if _jsonable(old.get(key)) != _jsonable(info.get(key))]
            if old_config != _yaml_ready(config):
                differing.append("hyper-parameters (config.yml)")
            if not differing:
                return True
            raise ValueError(
                f"{str(run_dir)!r} holds a failed run ({old.get('error')}) with other settings ({', '.join(differing)}"
                f" differ); rerun its own command, --resume {shlex.quote(str(run_dir))}, or choose another --out"
            )
        raise ValueError(
            f"{str(run_dir)!r} already holds a run ({old.get('algo')} on {old.get('env_id')}, seed "
            f"{old.get('seed')}); continue it with --resume {shlex.quote(str(run_dir))} or choose another --out"
        )
    if run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir())):
        raise ValueError(f"{str(run_dir)!r} exists and is not an empty directory; choose another --out")
    return False


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(_yaml_ready(value), default=str))


def env_spaces(env_id: str, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """Plain-JSON summaries of the env's observation and action spaces (stored in ``run.json``)."""
    env = gym.make(env_id, **dict(env_kwargs))
    try:
        return {
            "observation_space": runs.space_summary(env.observation_space),
            "action_space": runs.space_summary(env.action_space),
        }
    finally:
        env.close()


def prepare_run(settings: RunSettings, options: Options | None = None) -> Experiment:
    """Check every input of a new run and write its identity files; nothing is trained yet.

    Everything is checked before anything is written: the algorithm, env id
    and env kwargs, the hyper-parameter keys and their values' types and
    ranges, and the output directory.  If the output directory holds a run
    that *failed* with exactly these settings, that run is opened as by
    :func:`open_run` instead (it resumes from its newest complete
    checkpoint, or starts again from step 0), so the same command can be
    repeated after a failure.

    Raises
    ------
    ValueError
        On an unknown algorithm, env id or hyper-parameter key, a bad value,
        or an output directory that already holds something.
    FolderLockedError
        If another process trains the run in the output directory.
    """
    options = options or Options()
    algorithm = get_algorithm(settings.algo, check_framework(settings.framework))
    algorithm.cls  # noqa: B018 - refuse a framework that is not installed before anything else
    check_env_id(settings.env_id)
    if settings.timesteps is not None:
        _check_positive_int(settings.timesteps, "timesteps")
    if settings.n_envs is not None:
        _check_positive_int(settings.n_envs, "n_envs")
    _check_positive_int(settings.seed, "seed", minimum=0)
    _check_positive_int(settings.eval_freq, "eval_freq", minimum=0)
    _check_positive_int(settings.eval_episodes, "eval_episodes")
    _check_positive_int(settings.save_freq, "save_freq", minimum=0)
    vec_env = default_vec_env(settings.env_id) if settings.vec_env is None else settings.vec_env
    if vec_env not in VEC_ENVS:
        raise ValueError(f"vec_env must be one of {', '.join(map(repr, VEC_ENVS))}, got {vec_env!r}")
    run_dir = Path(settings.run_dir)
    if run_dir.exists() and not runs.is_run_dir(run_dir):
        _check_output_dir(run_dir, {}, {})
    config = load_hyperparams(algorithm, settings.env_id, settings.hyperparams, settings.hyperparams_file)
    if settings.timesteps is not None:
        config["n_timesteps"] = int(settings.timesteps)
    if settings.n_envs is not None:
        config["n_envs"] = int(settings.n_envs)
    config = {key: config[key] for key in sorted(config)}
    check_env_kwargs(settings.env_id, settings.env_kwargs)
    resolved = resolve_hyperparams(algorithm, config, settings.env_id, settings.env_kwargs)
    if settings.lagrangian is not None:
        if resolved.model_kwargs.get("replay_buffer_class") is HerReplayBuffer:
            raise ValueError("the Lagrangian penalty cannot be combined with HER (HER recomputes rewards)")
        check_lagrangian(**asdict(settings.lagrangian))
    info = {
        "format": runs.RUN_FORMAT,
        "format_version": runs.RUN_FORMAT_VERSION,
        "framework": algorithm.framework,
        "algo": algorithm.name,
        "env_id": settings.env_id,
        "env_kwargs": dict(settings.env_kwargs),
        "seed": int(settings.seed),
        "n_timesteps": resolved.n_timesteps,
        "n_envs": resolved.n_envs,
        "vec_env": vec_env,
        "eval_freq": int(settings.eval_freq),
        "eval_episodes": int(settings.eval_episodes),
        "save_freq": int(settings.save_freq),
        "lagrangian": asdict(settings.lagrangian) if settings.lagrangian is not None else None,
        "hyperparams_file": Path(settings.hyperparams_file).name if settings.hyperparams_file else None,
        **env_spaces(settings.env_id, settings.env_kwargs),
        "status": "created",
        "num_timesteps": 0,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    if algorithm.framework == "jax":
        info["jax_settings"] = jax_settings()
    if _check_output_dir(run_dir, info, config):
        error = runs.read_run_info(run_dir).get("error") or "see run.json"
        experiment = open_run(run_dir, None, options)
        experiment.notes.insert(0, f"run {str(run_dir)!r} failed earlier ({error}); taking it up again")
        return experiment
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = _lock_run(run_dir)
    if runs.is_run_dir(run_dir):
        lock.close()
        raise ValueError(f"another process created a run in {str(run_dir)!r} meanwhile; choose another --out")
    created: Experiment | None = None
    try:
        atomic_write_text(run_dir / "config.yml", yaml.safe_dump(_yaml_ready(config), sort_keys=True))
        atomic_write_text(run_dir / "args.yml", yaml.safe_dump(_yaml_ready(options.args), sort_keys=True))
        versions = package_versions(algorithm.framework)
        atomic_write_text(run_dir / "versions.yml", yaml.safe_dump(versions, sort_keys=False))
        _append_command(run_dir, options.command)
        write_json(run_dir / runs.RUN_FILE, info)
        created = Experiment(run_dir, info, config, options, lock=lock)
    except BaseException:
        if created is None:
            Experiment._discard_files(run_dir, lock)
        raise
    return created


def _yaml_ready(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _yaml_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_yaml_ready(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        return value.item()
    return value


def _append_command(run_dir: Path, command: str) -> None:
    if not command:
        return
    path = run_dir / "command.txt"
    previous = path.read_text() if path.exists() else ""
    atomic_write_text(path, previous + command + "\n")


def start_run(settings: RunSettings, options: Options | None = None):
    """:func:`prepare_run`, then train; returns the trained model."""
    experiment = prepare_run(settings, options)
    return experiment.train()


def open_run(run_dir: str | Path, timesteps: int | None = None, options: Options | None = None) -> Experiment:
    """The :class:`Experiment` of an existing run, ready to :meth:`~Experiment.train` from its newest checkpoint.

    Nothing in the run directory changes here: a new total is written (to
    ``run.json`` and ``config.yml``) and the command appended only once
    training starts.  The checkpoint chosen is the newest complete one
    (:func:`mobman.training.runs.find_checkpoint`); newer ones that fail
    their manifest are named in :attr:`Experiment.notes` and left alone.

    Parameters
    ----------
    timesteps:
        A new total; ``None`` keeps the run's own.  It may not be below the steps already trained.

    Raises
    ------
    ValueError
        If ``run_dir`` is not a run directory, has checkpoints of which none
        is complete, or ``timesteps`` is invalid, below the steps trained or
        already reached.
    FolderLockedError
        If another process trains the run.
    """
    options = options or Options()
    run_dir = Path(run_dir)
    info = runs.read_run_info(run_dir)
    check_framework(run_framework(info))
    if timesteps is not None:
        _check_positive_int(timesteps, "timesteps")
    lock = _lock_run(run_dir)
    try:
        try:
            config = yaml.safe_load((run_dir / "config.yml").read_text())
        except (OSError, yaml.YAMLError) as error:
            raise ValueError(f"run {str(run_dir)!r} has no readable config.yml: {error}") from None
        if not isinstance(config, dict):
            raise ValueError(f"run {str(run_dir)!r}: config.yml is not a mapping of hyper-parameters")
        choice = runs.find_checkpoint(run_dir)
        if choice.folder is None and choice.any_present:
            details = "; ".join(choice.explain()) or "no checkpoint is complete"
            raise ValueError(
                f"run {str(run_dir)!r} has checkpoints but none is complete ({details}); nothing was changed. "
                f"To train it again from step 0, move {runs.CHECKPOINTS}/ aside and resume again"
            )
        done = 0
        if choice.folder is not None:
            try:
                done = int(runs.read_json(choice.folder / runs.STATE_FILE)["num_timesteps"])
            except (OSError, ValueError, KeyError, TypeError) as error:
                raise ValueError(f"checkpoint {str(choice.folder)!r} has no readable state: {error}") from None
        total = info["n_timesteps"] if timesteps is None else int(timesteps)
        if timesteps is None:
            # Rollouts end past the total when it is no multiple of their length: the run has reached it then.
            total = max(total, done)
        if total < done:
            assert choice.folder is not None, "steps done are read from a checkpoint"
            raise ValueError(
                f"run {str(run_dir)!r} has trained {done} steps already (checkpoint {choice.folder.name}); "
                f"--timesteps {total} is below that: pass a total of at least {done}"
            )
        if total <= done and info.get("status") == "finished":
            raise ValueError(
                f"run {str(run_dir)!r} has finished its {info['n_timesteps']} steps; pass a larger --timesteps to "
                "extend it"
            )
        pending = timesteps is not None and int(timesteps) != info["n_timesteps"]
        info["n_timesteps"] = total
        config["n_timesteps"] = total
        experiment = Experiment(
            run_dir, info, config, options, resume=True, checkpoint_folder=choice.folder, notes=choice.explain(),
            lock=lock,
        )  # fmt: skip
        experiment._pending_config = pending
    except BaseException:
        lock.close()
        raise
    return experiment


def resume_run(run_dir: str | Path, timesteps: int | None = None, options: Options | None = None):
    """Continue a run from its newest complete checkpoint (from the start if it has none); returns the model."""
    return open_run(run_dir, timesteps, options).train(resume=True)
