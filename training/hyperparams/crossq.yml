# CrossQ (sb3-contrib) hyper-parameters, keyed by env id, in rl-zoo3's format.
# CrossQ has no target networks (no tau): batch normalisation in the critic, one update per
# step on average, the policy updated every third critic update.  Untuned here: SAC's
# reach settings with CrossQ's own learning rate and networks (actor [256, 256], critic [1024, 1024]).

mobman/Reach3R-v0: &reach
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  n_envs: 1
  normalize: "dict(norm_obs=True, norm_reward=False)"
  learning_rate: !!float 1e-3
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  gamma: 0.98
  train_freq: 8
  gradient_steps: 8
  policy_delay: 3
  ent_coef: auto
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], qf=[1024, 1024]))"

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
