# SePS (Christianos et al. 2021): agents clustered once from random-action transitions before training (200 env
# steps per slot, not counted in the budget); parameters shared within clusters, fixed for the rest of training.
# K chosen by the Davies-Bouldin index. The model starts with one copy (`sharing: fps`), which the clusters replace.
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
  sharing: fps  # the start: one copy, replaced by the SePS clusters before the first update
  callback:
    - sb3_mapd.SePSCallback:
        pretrain_steps: 200
        config: {n_clusters: null}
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
