"""Saving and restoring everything a run needs to continue: model, statistics, replay buffer, RNG states.

A checkpoint is complete or absent: its files are written into a hidden
temporary folder, ``manifest.json`` (sizes and SHA-256 of the others) is
written last, and the folder is renamed to ``checkpoints/step_<n>``.  Before
anything of a checkpoint is unpickled its manifest is verified
(:func:`mobman.training.runs.manifest_problem`).
"""

from __future__ import annotations

import os
import pickle
import random
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from mobman.eval.storage import atomic_write, atomic_write_pickle, write_json
from mobman.training import runs
from mobman.training.runs import RunLayout

#: Complete checkpoints kept per run (older ones are deleted once a newer one is in place).
KEEP_CHECKPOINTS = 2


def save_model_files(folder: Path, model: BaseAlgorithm, manifest: bool = True) -> None:
    """``model.zip`` and, where used, ``vecnormalize.pkl`` into ``folder``, each atomically, then the manifest.

    Parameters
    ----------
    manifest:
        Write ``manifest.json`` after the model files (``False`` when the
        caller adds more files and writes the manifest itself).
    """
    folder.mkdir(parents=True, exist_ok=True)
    (folder / RunLayout.MANIFEST_FILE).unlink(missing_ok=True)  # the folder is incomplete until the new manifest
    atomic_write(folder / RunLayout.MODEL_FILE, model.save)
    normalizer = model.get_vec_normalize_env()
    if normalizer is not None:
        atomic_write_pickle(folder / RunLayout.VECNORMALIZE_FILE, normalizer)
    else:
        (folder / RunLayout.VECNORMALIZE_FILE).unlink(missing_ok=True)
    if manifest:
        runs.write_manifest(folder)


#: ``(owner, attribute)`` of the JAX PRNG keys an SBX model draws from: the algorithm's key (updates,
#: target noise) and its policy's key and current noise key (actions in rollouts).
JAX_KEYS = (("model", "key"), ("policy", "key"), ("policy", "noise_key"))


def jax_keys(model: BaseAlgorithm | None) -> dict[str, np.ndarray]:
    """The JAX PRNG keys of an SBX ``model`` (see :data:`JAX_KEYS`) as NumPy arrays, by ``"owner.attribute"``.

    Empty for a torch model; JAX is never imported here (a key can only exist if it was).
    """
    jax = sys.modules.get("jax")
    if model is None or jax is None:
        return {}
    owners = {"model": model, "policy": getattr(model, "policy", None)}
    keys = {}
    for owner, attribute in JAX_KEYS:
        value = getattr(owners[owner], attribute, None)
        if isinstance(value, jax.Array):
            if jax.dtypes.issubdtype(value.dtype, jax.dtypes.prng_key):
                raise ValueError(f"{owner}.{attribute} is a typed JAX key; only raw uint32 keys are checkpointed")
            keys[f"{owner}.{attribute}"] = np.asarray(value)
    return keys


def rng_states(venv: VecEnv, model: BaseAlgorithm | None = None) -> dict[str, Any]:
    """The states of Python's, NumPy's and torch's global generators, of every env's ``np_random`` and,
    for an SBX model, of its JAX PRNG keys (:func:`jax_keys`).

    SB3's ``load`` seeds a model again from its seed, so a JAX key inside ``model.zip``
    would restart its stream on resume: the keys are kept here instead.  The model's
    action space (warm-up sampling) is reseeded by ``load`` as well.
    """
    states = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
        "envs": venv.get_attr("np_random"),
    }
    keys = jax_keys(model)
    if keys:
        states["jax_keys"] = keys
    return states


def restore_rng_states(states: dict[str, Any], venv: VecEnv, model: BaseAlgorithm | None = None) -> None:
    """Inverse of :func:`rng_states` (the env list must have the same length).

    The env generators are kept through the envs' next reset: SB3's ``load``
    has seeded the VecEnv again with the run's seed, which would otherwise
    replace them at that reset (and replay the run's first episodes).

    Raises
    ------
    ValueError
        If the checkpoint holds another number of env generators, or JAX keys
        for a model that has none of them (or none for an SBX model).
    """
    envs = states["envs"]
    if len(envs) != venv.num_envs:
        raise ValueError(f"checkpoint holds {len(envs)} env generators, the run has {venv.num_envs} envs")
    stored_keys = dict(states.get("jax_keys") or {})
    current_keys = jax_keys(model)
    if set(stored_keys) != set(current_keys):
        raise ValueError(
            f"checkpoint holds JAX keys {sorted(stored_keys) or 'none'}, the model has {sorted(current_keys) or 'none'}"
        )
    random.setstate(states["python"])
    np.random.set_state(states["numpy"])
    torch.set_rng_state(states["torch"])
    for index, generator in enumerate(envs):
        venv.set_attr("np_random", generator, indices=[index])
    venv.unwrapped._reset_seeds()
    if stored_keys:
        import jax.numpy as jnp

        assert model is not None, "JAX keys are a model's (checked above)"
        owners = {"model": model, "policy": model.policy}
        for name, value in stored_keys.items():
            owner, _, attribute = name.partition(".")
            setattr(owners[owner], attribute, jnp.asarray(value, dtype=jnp.uint32))


def save_checkpoint(run_dir: Path, model: BaseAlgorithm, state: dict[str, Any]) -> Path:
    """Write a complete checkpoint of ``model`` at its current ``num_timesteps`` and point ``latest.json`` at it.

    The files go into a hidden temporary folder, ``manifest.json`` last, and
    the folder is renamed to ``checkpoints/step_<n>``; only then is
    ``latest.json`` replaced.  A complete checkpoint already at that step is
    kept as it is.  Afterwards, of the checkpoints at earlier steps, the
    newest complete ones are kept up to :data:`KEEP_CHECKPOINTS` in all and
    the rest removed; checkpoints at later steps are never touched.

    Parameters
    ----------
    state:
        JSON-serialisable extra state (callbacks, Lagrangian multiplier).
    """
    layout = RunLayout(run_dir)
    root = layout.checkpoints
    root.mkdir(parents=True, exist_ok=True)
    final = layout.checkpoint(model.num_timesteps)
    if runs.manifest_problem(final, runs.CHECKPOINT_REQUIRED) is None:
        return final
    temporary = layout.temporary_checkpoint(model.num_timesteps)
    if temporary.exists():
        shutil.rmtree(temporary)
    temporary.mkdir()
    save_model_files(temporary, model, manifest=False)
    if isinstance(model, OffPolicyAlgorithm) and model.replay_buffer is not None:
        atomic_write(temporary / RunLayout.REPLAY_BUFFER_FILE, lambda file: pickle.dump(model.replay_buffer, file))
    venv = model.get_env()
    assert venv is not None, "a model in training has its env"
    atomic_write_pickle(temporary / RunLayout.RNG_FILE, rng_states(venv, model))
    write_json(temporary / RunLayout.STATE_FILE, {"num_timesteps": int(model.num_timesteps), **state})
    runs.write_manifest(temporary)
    _fsync_directory(temporary)
    if final.exists():  # an incomplete folder of the same step (checked above)
        shutil.rmtree(final)
    os.replace(temporary, final)
    _fsync_directory(root)
    write_json(layout.latest, {"checkpoint": final.name, "num_timesteps": int(model.num_timesteps)})
    _prune(layout, keep=final)
    return final


def _prune(layout: RunLayout, keep: Path) -> None:
    step = runs.checkpoint_step(keep)
    assert step is not None, f"{keep} is named as a checkpoint"
    # other folders (the temporary one an interrupted save left) have no step to sort by
    steps = {
        p: s
        for p in layout.checkpoints.iterdir()
        if p.is_dir() and p != keep and (s := runs.checkpoint_step(p)) is not None
    }
    earlier = sorted((p for p in steps if steps[p] < step), key=steps.__getitem__, reverse=True)
    kept = 1
    for folder in earlier:
        if kept < KEEP_CHECKPOINTS and runs.manifest_problem(folder, runs.CHECKPOINT_REQUIRED, legacy=True) is None:
            kept += 1
            continue
        shutil.rmtree(folder, ignore_errors=True)
    for leftover in layout.temporary_checkpoints():
        shutil.rmtree(leftover, ignore_errors=True)


def _fsync_directory(path: Path) -> None:
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def load_vec_normalize(folder: Path, venv: VecEnv) -> VecNormalize | None:
    """The checkpoint's ``VecNormalize`` around ``venv``, or ``None`` if the run used none.

    The caller verifies the checkpoint's manifest first (see :func:`mobman.training.runs.find_checkpoint`).
    """
    path = folder / RunLayout.VECNORMALIZE_FILE
    if not path.is_file():
        return None
    return VecNormalize.load(str(path), venv)


def load_replay_buffer(folder: Path, model: BaseAlgorithm) -> bool:
    """Put the checkpoint's replay buffer into ``model``; ``False`` if it has none."""
    path = folder / RunLayout.REPLAY_BUFFER_FILE
    if not path.is_file() or not isinstance(model, OffPolicyAlgorithm):
        return False
    # Truncating marks the episodes in progress at the checkpoint as ended,
    # since the envs restart from a reset.
    model.load_replay_buffer(str(path), truncate_last_traj=True)
    return True


def load_rng_states(folder: Path) -> dict[str, Any]:
    """The RNG states of a (verified) checkpoint."""
    with open(folder / RunLayout.RNG_FILE, "rb") as file:
        return pickle.load(file)
