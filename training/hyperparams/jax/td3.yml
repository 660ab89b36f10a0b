# TD3 (SBX, --framework jax) hyper-parameters, keyed by env id, in rl-zoo3's format (as ../td3.yml
# but for the vectorisation and the networks).
# Eight envs of the native vector env stepped at once and 8 updates per vector step: one update per
# transition, as with one env, with [128, 128] networks (the training guide's "Off-policy settings" has
# the measurements).

mobman/Reach3R-v0: &reach
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  noise_type: normal
  noise_std: 0.1
  learning_rate: !!float 1e-3
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.98
  train_freq: 1
  gradient_steps: 8
  policy_kwargs: "dict(net_arch=[128, 128])"

mobman/ReachRPR-v0:
  <<: *reach

mobman/ReachDualArm-v0:
  <<: *reach
  n_timesteps: !!float 5e5

mobman/Reach3RGoal-v0:
  <<: *reach
  policy: MultiInputPolicy
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"

# Path following (Remark 3): one more action channel, the path rate; episodes of 1200 steps.
mobman/PathFollow3R-v0:
  <<: *reach
  n_timesteps: !!float 5e5

mobman/PathFollowDualArm-v0:
  <<: *reach
  n_timesteps: !!float 5e5
