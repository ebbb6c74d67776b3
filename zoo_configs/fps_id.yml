# Full parameter sharing with a one-hot agent id appended to the observation.
# Budgets are agent-steps (SB3 timesteps: one per agent slot per env step).
default: &default
  n_envs: 8
  n_timesteps: !!float 2e6
  policy: MultiAgentPolicy
  n_steps: 50
  batch_size: 1200
  n_epochs: 5
  learning_rate: 0.001
  gamma: 0.95
  gae_lambda: 0.95
  ent_coef: 0.01
  clip_range: 0.2
  init: identical
  policy_kwargs: "dict(shallow_arch=[64, 64], deep_arch=[64], critic_arch=[64, 64])"

15a_3c: *default
15a_3c_shuffle: *default
30a_3c:
  <<: *default
  n_timesteps: !!float 4e6
30a_5c:
  <<: *default
  n_timesteps: !!float 4e6
30a_5c_super:
  <<: *default
  n_timesteps: !!float 4e6
30a_3c_shuffle:
  <<: *default
  n_timesteps: !!float 4e6
