"""Stable-Baselines3 agents for the mobman envs, trained into reproducible, resumable run directories.

* ``mobman-train`` / ``python -m mobman.training`` (:mod:`mobman.training.cli`)
  is a thin layer over the experiment manager
  (:mod:`mobman.training.experiment`): PPO, SAC, TD3, TQC, CrossQ and SAC + HER
  (``--algo her`` on ``mobman/Reach3RGoal-v0``), with torch (Stable-Baselines3,
  the default) or ``--framework jax`` (SBX, ``pip install "mobman[jax]"``).
* Hyper-parameters live in ``hyperparams/<algo>.yml``, keyed by env id, in
  rl-zoo3's format (:mod:`mobman.training.hyperparams`); unknown keys are refused.
* The settings and the hyper-parameter file of a run are resolved once into a
  frozen :class:`~mobman.training.plan.TrainingPlan` (:mod:`mobman.training.plan`),
  which the experiment trains; an entry's ``env_kwargs`` go to the env.
* A run directory (:mod:`mobman.training.runs`, laid out by ``RunLayout``)
  stores the resolved config, the CLI arguments, every command, package
  versions, TensorBoard logs, periodic evaluations and atomic checkpoints
  (model, VecNormalize statistics, replay buffer, RNG states); ``--resume
  RUN_DIR`` continues it.
* Constraint-aware training: the env's penalty weights (``--env-kwargs
  singularity_penalty=... constraint_penalty=...``), termination on
  violation (``--env-kwargs terminate_on_violation=true``) and a Lagrangian
  multiplier adapted toward a cost budget (``--lagrangian-budget 0.05``,
  :mod:`mobman.training.lagrangian`).
* ``python -m mobman.training.compare`` trains every algorithm over several
  seeds and scores them with ``mobman-eval``, on this machine or, with
  ``--ray ADDRESS``, as tasks on a Ray cluster (:mod:`mobman.training.cluster`);
  ``mobman-train tune`` searches hyper-parameters with Ray Tune, Optuna and
  ASHA (:mod:`mobman.training.tune`); ``python benchmarks/training_speed.py``
  (from the repository root) prints training throughput.

For the evaluation harness: :func:`load_policy` returns a policy whose
``predict`` takes raw env observations, and :func:`is_run_dir` recognises run
directories.
"""

from mobman.training.runs import TrainedPolicy, is_run_dir, load_policy

__all__ = ["TrainedPolicy", "is_run_dir", "load_policy"]
