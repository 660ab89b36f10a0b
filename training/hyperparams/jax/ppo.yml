# PPO (SBX, --framework jax) hyper-parameters, keyed by env id, in rl-zoo3's format.
# The same values as ../ppo.yml; policy_kwargs name flax activations (nn.tanh), not torch modules.

mobman/Reach3R-v0: &reach
  n_timesteps: !!float 2e6
  policy: MlpPolicy
  n_envs: 8
  normalize: true
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-1.0, ortho_init=False, activation_fn=nn.tanh, net_arch=dict(pi=[128, 128], vf=[128, 128]))"

mobman/ReachRPR-v0:
  <<: *reach

mobman/ReachDualArm-v0:
  <<: *reach
  n_timesteps: !!float 3e6

mobman/Reach3RGoal-v0:
  <<: *reach
  policy: MultiInputPolicy

# Path following (Remark 3): one more action channel, the path rate; episodes of 1200 steps.
mobman/PathFollow3R-v0:
  <<: *reach
  n_timesteps: !!float 3e6

mobman/PathFollowDualArm-v0:
  <<: *reach
  n_timesteps: !!float 3e6
