# No parameter sharing: every agent has its own shallow, deep and critic copies.
# Budgets are timesteps (SB3's num_timesteps: one per agent slot per env step), scaled with the number of agents N:
# n_timesteps x N / budget_agents (2e6 at 15 agents, 4e6 at 30; a scenario without an entry, e.g. 24a_4c, takes
# `default` and trains 2e6 x 24 / 15).
default: &default
  n_envs: 8
  n_timesteps: !!float 2e6
  budget_agents: 15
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
30a_3c: *default
30a_5c: *default
30a_5c_super: *default
30a_3c_shuffle: *default

# SMAX maps (JaxMARL's StarCraft micromanagement, `--env smax:<map>`, pip install sb3_mapd[smax]). One setting for
# every SMAX map, after JaxMARL's IPPO on SMAX (baselines/IPPO/config/ippo_rnn_smax.yaml: lr 0.004 annealed linearly
# to 0, clip 0.05, entropy 0.01, value-loss coefficient 0.5, gradient norm 0.25, gamma 0.99, gae_lambda 0.95,
# 4 epochs x 4 minibatches, 128-unit layers) with an MLP of two 128-unit layers instead of its GRU, and 32 copies x
# 128 steps per update (4096 env steps; JaxMARL: 128 x 128). The minibatch is a quarter of the rollout: batch_size =
# n_envs x n_steps x agents / 4, the only key of each map's entry below (smax_default's 5120 is that of 5 agents, as
# on 2s3z, for maps without an entry). SMAX's own time limit (max_steps 100) is kept. Budget: 2M env steps
# (budget_agents 1: n_timesteps 2M x the number of agents); SMAC papers train 10M.
# Pass --n-timesteps for more; the learning rate anneals to 0 over whatever budget the run is given.
smax_default: &smax_default
  n_envs: 32
  n_timesteps: !!float 2e6
  budget_agents: 1
  policy: MultiAgentPolicy
  n_steps: 128
  n_epochs: 4
  learning_rate: lin_0.004
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.25
  clip_range: 0.05
  batch_size: 5120
  init: identical
  policy_kwargs: "dict(shallow_arch=[128], deep_arch=[128], critic_arch=[128, 128])"

"smax:3m":  # 3 marines vs 3 marines
  <<: *smax_default
  batch_size: 3072
"smax:3s5z_vs_3s6z":  # 3 stalkers and 5 zealots vs 3 stalkers and 6 zealots
  <<: *smax_default
  batch_size: 8192
"smax:6h_vs_8z":  # 6 hydralisks vs 8 zealots
  <<: *smax_default
  batch_size: 6144
