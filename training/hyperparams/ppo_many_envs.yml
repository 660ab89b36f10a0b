# PPO hyper-parameters for many envs on the native vector env, keyed by env id, in rl-zoo3's format:
#   mobman-train --algo ppo --env mobman/Reach3R-v0 --env-kwargs backend=kinematic \
#       --conf-file training/hyperparams/ppo_many_envs.yml          (--vec-env native is the default)
# Massively parallel PPO: hundreds of envs with short rollouts each, large minibatches and few
# epochs, so the batched env and batched forward passes carry the cost.  ppo.yml (8 envs, 10 epochs)
# stays the configuration of the RL study; benchmarks/ppo_many_envs.py times both to the same
# success rate.  The learning rate is constant, so a run's length does not change its schedule.
# ReLU instead of ppo.yml's Tanh: cheaper on the CPU and, in the short runs that chose these values,
# no worse; 64-unit layers did not reach 90 % success within 3 M steps.  Tuned on Reach3R-v0 only.
# Its figures against ppo.yml: docs/results/ppo-many-envs.md (python -m mobman.eval.docs run ppo-many-envs).
# Deterministic success gains from the env's success bonus (success_bonus=50: every seed of three over
# 90 % at 2 M steps, docs/guide/training.md).  This file keeps the default reward, so the page's figures
# reproduce; train with the bonus by --env-kwargs success_bonus=50, or `env_kwargs: {success_bonus: 50.0}`
# in an entry of your own copy.

mobman/Reach3R-v0:
  n_timesteps: !!float 5e6
  policy: MlpPolicy
  n_envs: 256
  normalize: true
  n_steps: 32
  batch_size: 2048
  n_epochs: 3
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 1e-3
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-1.0, ortho_init=False, activation_fn=nn.ReLU, net_arch=dict(pi=[128, 128], vf=[128, 128]))"
