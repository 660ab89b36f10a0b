# TQC (sb3-contrib) hyper-parameters, keyed by env id, in rl-zoo3's format.

mobman/Reach3R-v0: &reach
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  n_envs: 1
  normalize: "dict(norm_obs=True, norm_reward=False)"
  learning_rate: !!float 7.3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.98
  tau: 0.02
  train_freq: 8
  gradient_steps: 8
  ent_coef: auto
  # 10 quantiles per critic, the top one of each dropped (10 %, near the 2 of 25 in the TQC paper):
  # 71 steps/s against 43 with 25 quantiles (`python benchmarks/training_speed.py --algos tqc`,
  # with and without `--hyperparams`), so a 300 k run takes about 1.5 h on one core, not 3 h.
  top_quantiles_to_drop_per_net: 1
  policy_kwargs: "dict(net_arch=[256, 256], n_critics=2, n_quantiles=10)"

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
