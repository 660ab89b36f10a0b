"""Callbacks of a training run: constraint statistics, checkpoints and periodic evaluation."""

from __future__ import annotations

import copy
import io
import math
from collections import deque
from pathlib import Path
from typing import Any, cast

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import unwrap_vec_normalize

from mobman.eval.storage import atomic_write
from mobman.training import checkpoint
from mobman.training.lagrangian import find_lagrangian
from mobman.training.runs import RunLayout


class ConstraintStatsCallback(BaseCallback):
    """Log per-episode statistics of the mobman ``info`` dicts to TensorBoard (under ``mobman/``).

    Over the last ``window`` finished training episodes: success rate, episode
    cost (sum of ``info["cost"]``) and cost rate (per step), largest and mean
    ``||J^dagger||``, smallest joint margin ``d(q, F^c)`` and final distance
    to the set-point; plus the Lagrangian multiplier when one is used.
    Infos without these keys (non-mobman envs) are skipped.
    """

    KEYS = (
        "success_rate",
        "ep_cost",
        "ep_cost_rate",
        "ep_jpinv_max",
        "ep_jpinv_mean",
        "ep_margin_min",
        "final_distance",
    )

    def __init__(self, window: int = 100, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.window = window
        self.history: dict[str, deque] = {key: deque(maxlen=window) for key in self.KEYS}

    def _on_training_start(self) -> None:
        n = self.training_env.num_envs
        self._cost = np.zeros(n)
        self._length = np.zeros(n)
        self._jpinv_sum = np.zeros(n)
        self._jpinv_max = np.zeros(n)
        self._margin_min = np.full(n, math.inf)

    def _on_step(self) -> bool:
        infos = self.locals.get("infos", ())
        dones = self.locals.get("dones", np.zeros(len(infos), dtype=bool))
        # Whole-batch arithmetic: a loop over 512 rows cost about as much as the native vector env's step of them.
        rows = np.array([index for index, info in enumerate(infos) if "jpinv_norm" in info], dtype=np.int64)
        if rows.size:
            measured = [infos[index] for index in rows.tolist()]
            jpinv = np.array([float(info["jpinv_norm"]) for info in measured])
            self._cost[rows] += np.array([float(info.get("cost", 0.0)) for info in measured])
            self._length[rows] += 1
            self._jpinv_sum[rows] += jpinv
            self._jpinv_max[rows] = np.maximum(self._jpinv_max[rows], jpinv)
            margin = np.array([float(info["joint_margin"]) for info in measured])
            self._margin_min[rows] = np.minimum(self._margin_min[rows], margin)
            for index in rows[np.asarray(dones, dtype=bool)[rows]].tolist():
                self._finish(index, infos[index])
        if any(self.history[key] for key in self.KEYS):
            for key in self.KEYS:
                if self.history[key]:
                    self.logger.record(f"mobman/{key}", float(np.mean(self.history[key])))
        lagrangian = find_lagrangian(self.training_env)
        if lagrangian is not None:
            for name, value in lagrangian.log_values().items():
                self.logger.record(f"lagrangian/{name}", value)
        return True

    def _finish(self, index: int, info: dict[str, Any]) -> None:
        length = max(self._length[index], 1.0)
        self.history["success_rate"].append(float(bool(info.get("is_success", False))))
        self.history["ep_cost"].append(self._cost[index])
        self.history["ep_cost_rate"].append(self._cost[index] / length)
        self.history["ep_jpinv_max"].append(self._jpinv_max[index])
        self.history["ep_jpinv_mean"].append(self._jpinv_sum[index] / length)
        self.history["ep_margin_min"].append(self._margin_min[index])
        self.history["final_distance"].append(float(info.get("distance", math.nan)))
        self._cost[index] = 0.0
        self._length[index] = 0.0
        self._jpinv_sum[index] = 0.0
        self._jpinv_max[index] = 0.0
        self._margin_min[index] = math.inf


def sync_normalization(training_env, eval_env) -> None:
    """Copy the training env's ``VecNormalize`` statistics into the eval env's ``VecNormalize``.

    SB3's ``sync_envs_normalization`` walks both wrapper chains in lockstep and
    refuses chains of different shape; here the training env may carry the
    Lagrangian penalty under its ``VecNormalize`` while the eval env scores
    the unpenalised reward, so the two ``VecNormalize`` layers are found
    independently.  Nothing happens when either env is not normalised.
    """
    source, target = unwrap_vec_normalize(training_env), unwrap_vec_normalize(eval_env)
    if source is None or target is None:
        return
    target.obs_rms = copy.deepcopy(source.obs_rms)
    target.ret_rms = copy.deepcopy(source.ret_rms)


class RunEvalCallback(BaseCallback):
    """Periodic evaluation on a separate env (SB3's ``EvalCallback`` behaviour), written atomically into a run.

    Every ``eval_freq`` calls (steps of the vectorised env) the current policy
    plays ``n_eval_episodes`` deterministic episodes on ``eval_env``, whose
    ``VecNormalize`` statistics are first synchronised with the training
    env's.  Logged: ``eval/mean_reward``, ``eval/mean_ep_length``,
    ``eval/success_rate``; the history goes to ``evaluations.npz`` (the keys
    SB3 uses, plus ``successes``) and a new best mean reward saves ``best/``.
    :meth:`state_dict` / :meth:`load_state_dict` carry all of this across a resume.
    """

    def __init__(self, eval_env, run_dir: Path, eval_freq: int, n_eval_episodes: int, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.eval_env = eval_env
        self.run_dir = Path(run_dir)
        self.eval_freq = int(eval_freq)
        self.n_eval_episodes = int(n_eval_episodes)
        self.best_mean_reward = -math.inf
        self.evaluations_timesteps: list[int] = []
        self.evaluations_results: list[list[float]] = []
        self.evaluations_length: list[list[int]] = []
        self.evaluations_successes: list[list[bool]] = []

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self.evaluate()
        return True

    def evaluate(self) -> float:
        """Run one evaluation now; returns its mean episode reward."""
        sync_normalization(self.training_env, self.eval_env)
        successes: list[bool] = []

        def record_success(local_vars: dict[str, Any], _globals: dict[str, Any]) -> None:
            if local_vars["done"]:
                successes.append(bool(local_vars["info"].get("is_success", False)))

        episodes = evaluate_policy(
            self.model,
            self.eval_env,
            n_eval_episodes=self.n_eval_episodes,
            deterministic=True,
            return_episode_rewards=True,
            callback=record_success,
        )
        # return_episode_rewards: per-episode lists, not the means SB3's return type also allows
        rewards, lengths = cast("tuple[list[float], list[int]]", episodes)
        mean_reward = float(np.mean(rewards))
        self.evaluations_timesteps.append(int(self.num_timesteps))
        self.evaluations_results.append([float(r) for r in rewards])
        self.evaluations_length.append([int(n) for n in lengths])
        self.evaluations_successes.append(successes)
        self.logger.record("eval/mean_reward", mean_reward)
        self.logger.record("eval/mean_ep_length", float(np.mean(lengths)))
        if successes:
            self.logger.record("eval/success_rate", float(np.mean(successes)))
        self.logger.dump(self.num_timesteps)
        if self.verbose:
            print(f"eval at {self.num_timesteps} steps: mean reward {mean_reward:.2f}")
        self._write_history()
        if mean_reward > self.best_mean_reward:
            self.best_mean_reward = mean_reward
            folder = RunLayout(self.run_dir).best
            folder.mkdir(exist_ok=True)
            checkpoint.save_model_files(folder, self.model)
        return mean_reward

    def _write_history(self) -> None:
        arrays: dict[str, Any] = {
            "timesteps": np.array(self.evaluations_timesteps),
            "results": np.array(self.evaluations_results),
            "ep_lengths": np.array(self.evaluations_length),
            "successes": np.array(self.evaluations_successes, dtype=bool),
        }

        def write(file) -> None:
            buffer = io.BytesIO()
            np.savez(buffer, **arrays)
            file.write(buffer.getvalue())

        atomic_write(RunLayout(self.run_dir).evaluations, write)

    def state_dict(self) -> dict[str, Any]:
        return {
            "timesteps": list(self.evaluations_timesteps),
            "results": self.evaluations_results,
            "ep_lengths": self.evaluations_length,
            "successes": self.evaluations_successes,
            "best_mean_reward": self.best_mean_reward if math.isfinite(self.best_mean_reward) else None,
            "calls_at_checkpoint": int(self.n_calls),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.evaluations_timesteps = list(state["timesteps"])
        self.evaluations_results = [list(row) for row in state["results"]]
        self.evaluations_length = [list(row) for row in state["ep_lengths"]]
        self.evaluations_successes = [list(row) for row in state["successes"]]
        best = state["best_mean_reward"]
        self.best_mean_reward = -math.inf if best is None else float(best)
        self.n_calls = int(state["calls_at_checkpoint"])


class CheckpointEveryCallback(BaseCallback):
    """Write a complete checkpoint (see :func:`mobman.training.checkpoint.save_checkpoint`) every ``save_freq`` steps.

    Checkpoints are taken at the start of a rollout, i.e. right after a
    training update, so the model, the statistics and the replay buffer agree
    with ``num_timesteps`` and a resume continues exactly.  The same holds for
    a stop asked for while training (SIGINT, see :meth:`request_stop`): the
    rollout in progress and its update finish, the checkpoint is written at
    the next rollout start and training stops there, so nothing trained is
    lost.

    Parameters
    ----------
    run_dir:
        The run directory.
    save_freq:
        Env steps (summed over envs) between checkpoints.
    state_providers:
        Objects with ``state_dict()`` whose state goes into ``state.json``, by name.
    """

    def __init__(self, run_dir: Path, save_freq: int, state_providers: dict[str, Any], verbose: int = 0) -> None:
        super().__init__(verbose)
        self.run_dir = Path(run_dir)
        self.save_freq = int(save_freq)
        self.state_providers = state_providers
        self.last_saved = 0
        self.stop_requested = False
        #: Whether training stopped at a rollout start after :meth:`request_stop` (a checkpoint was written there).
        self.stopped = False

    def request_stop(self) -> None:
        """Stop at the next rollout start, after writing a checkpoint there."""
        self.stop_requested = True

    def _on_training_start(self) -> None:
        self.last_saved = self.model.num_timesteps

    def _on_rollout_start(self) -> None:
        if self.stop_requested:
            self.save()
            self.stopped = True
        elif self.save_freq > 0 and self.model.num_timesteps - self.last_saved >= self.save_freq:
            self.save()

    def _on_step(self) -> bool:
        # Returning False ends learn(); the env step just taken is not in the checkpoint.
        return not self.stopped

    def save(self) -> Path:
        state = {name: provider.state_dict() for name, provider in self.state_providers.items()}
        folder = checkpoint.save_checkpoint(self.run_dir, self.model, state)
        self.last_saved = self.model.num_timesteps
        if self.verbose:
            print(f"checkpoint at {self.model.num_timesteps} steps: {folder.name}")
        return folder
