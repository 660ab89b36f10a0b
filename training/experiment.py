"""The experiment manager: one training run from its plan to a complete run directory.

:func:`start_run` resolves a new run's settings into a plan
(:func:`~mobman.training.plan.plan_run`), writes the run directory's
identity files and trains; :func:`resume_run` continues a run from its
newest checkpoint with the timestep counter, the schedules, the replay
buffer, the RNG states and the TensorBoard run carried on.  The CLI in
:mod:`mobman.training.cli` is a thin layer over these two.  A run's
framework (``torch`` or ``jax``, see :mod:`mobman.training.algorithms`) only
chooses the algorithm class: envs, callbacks, checkpoints and the run
directory are the same for both.  Every path in the run directory comes from
:class:`~mobman.training.runs.RunLayout`.
"""

from __future__ import annotations

import contextlib
import json
import shlex
import signal
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from mobman.envs.robot import check_integer
from mobman.eval.machine import available_cores
from mobman.eval.machine import package_versions as package_versions_of
from mobman.eval.storage import atomic_write_text, exclusive_lock, write_json
from mobman.training import checkpoint, runs
from mobman.training.algorithms import DEFAULT_FRAMEWORK, check_framework
from mobman.training.callbacks import CheckpointEveryCallback, ConstraintStatsCallback, RunEvalCallback
from mobman.training.environment import EVAL_SEED_OFFSET, make_vec_env
from mobman.training.lagrangian import LagrangianPenalty, find_lagrangian
from mobman.training.plan import (
    IDENTITY_KEYS,
    LagrangianSettings,
    Resolved,
    RunSettings,
    TrainingPlan,
    plan_of_run,
    plan_run,
    resolve_hyperparams,
    run_framework,
)
from mobman.training.runs import RunLayout

__all__ = [
    "Experiment",
    "LagrangianSettings",
    "Options",
    "Resolved",
    "RunSettings",
    "TrainingPlan",
    "open_run",
    "prepare_run",
    "resolve_hyperparams",
    "resume_run",
    "start_run",
]

#: Packages whose versions every run records.
RECORDED_PACKAGES = ("mobman", "stable-baselines3", "sb3-contrib", "torch", "gymnasium", "numpy", "pymunk", "pyyaml")

#: Packages a ``jax`` run records as well.
JAX_PACKAGES = ("sbx-rl", "jax", "jaxlib", "flax", "optax")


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


def _action_noise(spec: tuple[str, float], venv: VecEnv):
    noise_type, std = spec
    shape = venv.action_space.shape
    assert shape is not None, "action noise is drawn for Box actions"
    size = int(np.prod(shape))
    cls = NormalActionNoise if noise_type == "normal" else OrnsteinUhlenbeckActionNoise
    return cls(mean=np.zeros(size), sigma=std * np.ones(size))


# ------------------------------------------------------------------ the run
class Experiment:
    """One run directory and the objects that train it, from a :class:`~mobman.training.plan.TrainingPlan`.

    Use :func:`start_run`, :func:`prepare_run`, :func:`open_run` or
    :func:`resume_run` rather than the constructor.  From
    :func:`prepare_run` / :func:`open_run` until :meth:`train` returns (or
    :meth:`close`), the experiment holds the run directory's exclusive lock,
    so no second process trains the same run.

    Attributes
    ----------
    plan:
        What the run is (read-only); the experiment reads nothing else to train it.
    layout:
        The run directory's paths.
    resume:
        Whether :meth:`train` continues the run from :attr:`checkpoint_folder`
        (``None``: from step 0) rather than starting it.
    notes:
        Messages for the user about how the run was opened (checkpoints
        skipped and why, a failed run taken up again).
    stopped_at:
        After an interruption: the checkpoint written when it stopped, or
        ``None`` when it stopped at once (the previous checkpoint stands).
    num_timesteps:
        Steps trained, as ``run.json`` last recorded them.

    The constructor's ``record`` is the content of ``run.json`` (the plan's
    :meth:`~mobman.training.plan.TrainingPlan.record` and the run's status),
    which the experiment writes back as the status changes and never reads.
    """

    def __init__(
        self,
        run_dir: Path,
        plan: TrainingPlan,
        record: dict[str, Any],
        options: Options,
        resume: bool = False,
        checkpoint_folder: Path | None = None,
        notes: list[str] | None = None,
        lock: contextlib.ExitStack | None = None,
    ) -> None:
        self.layout = RunLayout(run_dir)
        self.plan = plan
        self.options = options
        self.resume = resume
        self.checkpoint_folder = checkpoint_folder
        self.notes = list(notes or [])
        self.stopped_at: Path | None = None
        self.num_timesteps = int(record.get("num_timesteps") or 0)
        self._record = record
        self._lock = lock if lock is not None else contextlib.ExitStack()
        self._pending_config = False
        self.model = None

    @property
    def run_dir(self) -> Path:
        return self.layout.root

    @property
    def resolved(self) -> Resolved:
        """The plan's resolved hyper-parameters."""
        return self.plan.hyperparams

    def close(self) -> None:
        """Release the run directory's lock (done by :meth:`train` when it returns or raises)."""
        self._lock.close()

    # ------------------------------------------------------------ envs
    def _train_env(self, seed: int | None) -> VecEnv:
        plan = self.plan
        subprocess = plan.vec_env == "subproc"
        with _sigint_ignored() if subprocess else contextlib.nullcontext():
            venv = make_vec_env(plan.env_id, plan.n_envs, plan.env_kwargs, seed, vec_env=plan.vec_env)
        if plan.lagrangian is not None:
            venv = LagrangianPenalty(venv, **asdict(plan.lagrangian))
        return venv

    def _eval_env(self) -> VecEnv:
        plan = self.plan
        venv = make_vec_env(plan.env_id, 1, plan.env_kwargs, plan.seed + EVAL_SEED_OFFSET, vec_env="dummy")
        normalize = plan.hyperparams.normalize
        if normalize is not None:
            venv = VecNormalize(venv, **{**normalize, "training": False, "norm_reward": False})
        return venv

    # ------------------------------------------------------------ model
    def _new_model(self):
        plan = self.plan
        hyperparams = plan.hyperparams
        algorithm_class = plan.algorithm.cls
        set_random_seed(plan.seed)
        venv = self._train_env(plan.seed)
        if hyperparams.normalize is not None:
            venv = VecNormalize(venv, **hyperparams.normalize)
        kwargs = dict(hyperparams.model_kwargs)
        if "action_noise" in kwargs:
            kwargs["action_noise"] = _action_noise(kwargs["action_noise"], venv)
        try:
            model = algorithm_class(
                hyperparams.policy,
                venv,
                seed=plan.seed,
                verbose=self.options.verbose,
                device="cpu",
                tensorboard_log=str(self.layout.tensorboard),
                **kwargs,
            )
        except (TypeError, ValueError, AssertionError, KeyError) as error:
            venv.close()
            raise ValueError(f"{algorithm_class.__name__} refuses these hyper-parameters: {error}") from None
        return model

    def _restored_model(self, folder: Path, state: dict[str, Any]):
        venv = self._train_env(seed=None)
        lagrangian = find_lagrangian(venv)
        if lagrangian is not None and "lagrangian" in state:
            lagrangian.load_state_dict(state["lagrangian"])
        normalized = checkpoint.load_vec_normalize(folder, venv)
        venv = normalized if normalized is not None else venv
        model = self.plan.algorithm.cls.load(
            folder / RunLayout.MODEL_FILE,
            env=venv,
            device="cpu",
            tensorboard_log=str(self.layout.tensorboard),
            verbose=self.options.verbose,
        )
        checkpoint.load_replay_buffer(folder, model)
        loaded = model.get_env()
        assert loaded is not None, "load was given the env"
        checkpoint.restore_rng_states(checkpoint.load_rng_states(folder), loaded, model)
        return model

    # ------------------------------------------------------------ training
    def train(self, resume: bool | None = None) -> Any:
        """Train to the plan's ``n_timesteps`` steps and return the model.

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
            if self.layout.run_file.exists():
                self._update_record(status="failed", error=f"{type(error).__name__}: {error}")
            raise
        finally:
            self.close()

    def _train(self, resume: bool) -> Any:
        threads = self.options.torch_threads
        torch.set_num_threads(available_cores() if threads == 0 else threads)
        if resume:
            if self._pending_config:
                _write_config(self.layout, self.plan.config)
            _append_command(self.layout, self.options.command)
        folder = self.checkpoint_folder if resume else None
        state: dict[str, Any] = {}
        if folder is not None:
            state = runs.read_json(folder / RunLayout.STATE_FILE)
            model = self._restored_model(folder, state)
        else:
            try:
                model = self._new_model()
            except ValueError:
                if not resume:
                    self._discard_new_run()
                raise
        self.model = model
        plan = self.plan
        remaining = plan.n_timesteps - model.num_timesteps
        providers: dict[str, Any] = {}
        lagrangian = find_lagrangian(model.get_env())
        if lagrangian is not None:
            providers["lagrangian"] = lagrangian
        callbacks: list = [ConstraintStatsCallback()]
        if plan.eval_freq > 0:
            evaluation = RunEvalCallback(
                self._eval_env(),
                self.run_dir,
                eval_freq=max(1, plan.eval_freq // plan.n_envs),
                n_eval_episodes=plan.eval_episodes,
                verbose=self.options.verbose,
            )
            if "evaluation" in state:
                evaluation.load_state_dict(state["evaluation"])
            providers["evaluation"] = evaluation
            callbacks.append(evaluation)
        callbacks.extend(self.options.callbacks)
        saver = CheckpointEveryCallback(self.run_dir, plan.save_freq, providers, verbose=self.options.verbose)
        callbacks.append(saver)
        self._record.pop("error", None)
        self._update_record(status="running", num_timesteps=int(model.num_timesteps))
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
                        tb_log_name=plan.algorithm.cls.__name__,
                        reset_num_timesteps=folder is None,
                        progress_bar=self.options.progress_bar,
                        **learn_kwargs,
                    )
        except KeyboardInterrupt:
            # A second SIGINT mid-rollout: the model is ahead of any consistent state, so nothing is saved.
            self._update_record(
                status="interrupted",
                num_timesteps=_checkpoint_steps(self.run_dir),
                training_seconds=self._training_seconds(started),
            )
            _close(model, callbacks)
            raise
        except BaseException:
            _close(model, callbacks)
            raise
        if saver.stopped:
            self.stopped_at = runs.latest_checkpoint(self.run_dir)
            self._update_record(
                status="interrupted",
                num_timesteps=_checkpoint_steps(self.run_dir),
                training_seconds=self._training_seconds(started),
            )
            _close(model, callbacks)
            raise KeyboardInterrupt
        elapsed = time.perf_counter() - started
        saver.save()
        checkpoint.save_model_files(self.layout.final, model)
        self._update_record(
            status="finished",
            num_timesteps=int(model.num_timesteps),
            last_session_steps_per_second=(model.num_timesteps - steps_before) / elapsed if elapsed > 0 else None,
            training_seconds=self._training_seconds(started),
        )
        _close(model, callbacks)
        return model

    def _discard_new_run(self) -> None:
        """Remove the identity files of a run that could not even start, so the same command can be retried."""
        self._discard_files(self.layout, self._lock)

    @staticmethod
    def _discard_files(layout: RunLayout, lock: contextlib.ExitStack) -> None:
        lock.close()
        for name in (*RunLayout.IDENTITY_FILES, RunLayout.LOCK_FILE):
            (layout.root / name).unlink(missing_ok=True)
        try:
            layout.root.rmdir()
        except OSError:
            pass

    def _training_seconds(self, started: float) -> float:
        """The run's training wall time so far: its earlier sessions' (``run.json``) and this one's since ``started``.

        Every session counts whole, an interrupted one too (the steps it took
        after its last checkpoint are trained again on resume, and that time
        was spent), so it is what the run cost, not what it would cost alone.
        """
        earlier = self._record.get("training_seconds")
        earlier = float(earlier) if isinstance(earlier, (int, float)) and not isinstance(earlier, bool) else 0.0
        return earlier + (time.perf_counter() - started)

    def _update_record(self, **changes: Any) -> None:
        """Write ``changes`` to the run's status in ``run.json`` (the plan's part stays as it is)."""
        self._record.update(changes)
        self._record["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        self.num_timesteps = int(self._record.get("num_timesteps") or 0)
        write_json(self.layout.run_file, self._record)


def _checkpoint_steps(run_dir: Path) -> int:
    """Steps of the newest complete checkpoint (0 without one): what a resume starts from."""
    folder = runs.latest_checkpoint(run_dir)
    if folder is None:
        return 0
    return int(runs.read_json(folder / RunLayout.STATE_FILE)["num_timesteps"])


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


def _check_output_dir(layout: RunLayout, plan: TrainingPlan | None) -> bool:
    """Whether the run directory holds a failed run of exactly this plan, to take up again.

    ``False`` for a missing or empty directory; any other content is refused
    (a run is always refused when ``plan`` is ``None``).
    """
    run_dir = layout.root
    if runs.is_run_dir(run_dir):
        _probe_lock(run_dir)
        old = runs.read_run_info(run_dir)
        if old.get("status") == "failed" and plan is not None:
            try:
                old_config = yaml.safe_load(layout.config_file.read_text())
            except (OSError, yaml.YAMLError):
                old_config = None
            old = {**old, "framework": run_framework(old)}  # runs from before frameworks existed are torch runs
            record = plan.record()
            differing = [key for key in IDENTITY_KEYS if _jsonable(old.get(key)) != _jsonable(record.get(key))]
            if old_config != _yaml_ready(plan.config):
                differing.append(f"hyper-parameters ({RunLayout.CONFIG_FILE})")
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


def prepare_run(settings: RunSettings, options: Options | None = None) -> Experiment:
    """Resolve a new run's settings into a plan and write its identity files; nothing is trained yet.

    Everything is checked before anything is written: the algorithm, env id
    and env kwargs, the hyper-parameter keys and their values' types and
    ranges (:func:`~mobman.training.plan.plan_run`), and the output
    directory.  If the output directory holds a run that *failed* with
    exactly this plan, that run is opened as by :func:`open_run` instead (it
    resumes from its newest complete checkpoint, or starts again from step
    0), so the same command can be repeated after a failure.

    Raises
    ------
    ValueError
        On an unknown algorithm, env id or hyper-parameter key, a bad value,
        or an output directory that already holds something.
    FolderLockedError
        If another process trains the run in the output directory.
    """
    options = options or Options()
    layout = RunLayout(settings.run_dir)
    run_dir = layout.root
    if run_dir.exists() and not runs.is_run_dir(run_dir):
        _check_output_dir(layout, None)
    plan = plan_run(settings)
    if _check_output_dir(layout, plan):
        error = runs.read_run_info(run_dir).get("error") or f"see {RunLayout.RUN_FILE}"
        experiment = open_run(run_dir, None, options, plan=plan)
        experiment.notes.insert(0, f"run {str(run_dir)!r} failed earlier ({error}); taking it up again")
        return experiment
    record = {**plan.record(), "status": "created", "num_timesteps": 0, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = _lock_run(run_dir)
    if runs.is_run_dir(run_dir):
        lock.close()
        raise ValueError(f"another process created a run in {str(run_dir)!r} meanwhile; choose another --out")
    created: Experiment | None = None
    try:
        _write_config(layout, plan.config)
        atomic_write_text(layout.args_file, yaml.safe_dump(_yaml_ready(options.args), sort_keys=True))
        versions = package_versions(plan.algorithm.framework)
        atomic_write_text(layout.versions_file, yaml.safe_dump(versions, sort_keys=False))
        _append_command(layout, options.command)
        write_json(layout.run_file, record)
        created = Experiment(run_dir, plan, record, options, lock=lock)
    except BaseException:
        if created is None:
            Experiment._discard_files(layout, lock)
        raise
    return created


def _yaml_ready(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _yaml_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_yaml_ready(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        return value.item()
    return value


def _write_config(layout: RunLayout, config: Mapping[str, Any]) -> None:
    atomic_write_text(layout.config_file, yaml.safe_dump(_yaml_ready(config), sort_keys=True))


def _append_command(layout: RunLayout, command: str) -> None:
    if not command:
        return
    path = layout.command_file
    previous = path.read_text() if path.exists() else ""
    atomic_write_text(path, previous + command + "\n")


def start_run(settings: RunSettings, options: Options | None = None):
    """:func:`prepare_run`, then train; returns the trained model."""
    experiment = prepare_run(settings, options)
    return experiment.train()


def open_run(
    run_dir: str | Path, timesteps: int | None = None, options: Options | None = None, plan: TrainingPlan | None = None
) -> Experiment:
    """The :class:`Experiment` of an existing run, ready to :meth:`~Experiment.train` from its newest checkpoint.

    The run's plan comes from its ``run.json`` and ``config.yml``
    (:func:`~mobman.training.plan.plan_of_run`).  Nothing in the run
    directory changes here: a new total is written (to ``run.json`` and
    ``config.yml``) and the command appended only once training starts.  The
    checkpoint chosen is the newest complete one
    (:func:`mobman.training.runs.find_checkpoint`); newer ones that fail
    their manifest are named in :attr:`Experiment.notes` and left alone.

    Parameters
    ----------
    timesteps:
        A new total; ``None`` keeps the run's own.  It may not be below the steps already trained.
    plan:
        The run's plan where the caller has it already (:func:`prepare_run` taking up a failed run
        whose ``run.json`` and ``config.yml`` it has compared with its own); ``None`` reads it from the run.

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
    layout = RunLayout(run_dir)
    run_dir = layout.root
    info = runs.read_run_info(run_dir)
    check_framework(run_framework(info))
    if timesteps is not None:
        check_integer("timesteps", timesteps, 1)
    lock = _lock_run(run_dir)
    try:
        try:
            config = yaml.safe_load(layout.config_file.read_text())
        except (OSError, yaml.YAMLError) as error:
            raise ValueError(f"run {str(run_dir)!r} has no readable {RunLayout.CONFIG_FILE}: {error}") from None
        if not isinstance(config, dict):
            raise ValueError(f"run {str(run_dir)!r}: {RunLayout.CONFIG_FILE} is not a mapping of hyper-parameters")
        choice = runs.find_checkpoint(run_dir)
        if choice.folder is None and choice.any_present:
            details = "; ".join(choice.explain()) or "no checkpoint is complete"
            raise ValueError(
                f"run {str(run_dir)!r} has checkpoints but none is complete ({details}); nothing was changed. "
                f"To train it again from step 0, move {RunLayout.CHECKPOINTS}/ aside and resume again"
            )
        done = 0
        if choice.folder is not None:
            try:
                done = int(runs.read_json(choice.folder / RunLayout.STATE_FILE)["num_timesteps"])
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
        plan = plan_of_run(info, {**config, "n_timesteps": total}) if plan is None else plan.with_timesteps(total)
        record = {**info, "n_timesteps": total}
        experiment = Experiment(
            run_dir, plan, record, options, resume=True, checkpoint_folder=choice.folder, notes=choice.explain(),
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
