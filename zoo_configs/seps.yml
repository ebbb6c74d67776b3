# SePS (Christianos et al. 2021): agents clustered once from random-action transitions before training (200 env
# steps per slot, not counted in the budget); parameters shared within clusters, fixed for the rest of training.
# K chosen by the Davies-Bouldin index. The model starts with one copy (`sharing: fps`), which the clusters replace.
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
  sharing: fps  # the start: one copy, replaced by the SePS clusters before the first update
  callback: &seps_callback
    - sb3_mapd.SePSCallback  # its defaults: 200 steps of every slot, K by the Davies-Bouldin index
  policy_kwargs: "dict(shallow_arch=[64, 64], deep_arch=[64], critic_arch=[64, 64])"

15a_3c: *default
15a_3c_shuffle: *default
30a_3c: *default
30a_5c: *default
30a_5c_super: *default
30a_3c_shuffle: *default

# SMAX maps (JaxMARL's StarCraft micromanagement, `--env smax:<map>`, pip install sb3_mapd[smax]). The hyper-parameters
# are those of MAPPO on SMAC (Yu et al. 2022, "The Surprising Effectiveness of PPO in Cooperative Multi-Agent Games",
# and the SMAC scripts of its code, marlbenchmark/on-policy), not tuned here: learning rate 5e-4, gamma 0.99,
# gae_lambda 0.95, clip 0.2, entropy 0.01, value-loss coefficient 1, gradient norm 10, 64-unit layers, 5 epochs
# (MAPPO's value on the hard maps; one value for all maps here) on one minibatch, the whole rollout (batch_size =
# n_envs x n_steps x agents), and 3200 env steps per update (MAPPO: 8 envs x 400 steps; here 32 copies x 100 steps, as
# the batched JAX env makes copies cheap). SMAX's own time limit (max_steps 100) is kept.
# Budget: SMAC papers train 10M env steps (80M timesteps on 3s5z_vs_3s6z). For a CPU these configs train 2M env
# steps (budget_agents 1: n_timesteps 2M x the number of agents); 3m is usually solved well within that in the SMAC
# literature, the hard maps 3s5z_vs_3s6z and 6h_vs_8z are not expected to reach the literature's win rates. Pass --n-timesteps for more.
# SePS: the callback of `default` above, unchanged.
smax_default: &smax_default
  n_envs: 32
  n_timesteps: !!float 2e6
  budget_agents: 1
  policy: MultiAgentPolicy
  n_steps: 100
  n_epochs: 5
  learning_rate: 0.0005
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.01
  vf_coef: 1.0
  max_grad_norm: 10.0
  clip_range: 0.2
  init: identical
  sharing: fps  # the start: one copy, replaced by the SePS clusters before the first update
  callback: *seps_callback
  policy_kwargs: "dict(shallow_arch=[64, 64], deep_arch=[64], critic_arch=[64, 64])"

"smax:3m":  # 3 marines vs 3 marines
  <<: *smax_default
  batch_size: 9600
"smax:3s5z_vs_3s6z":  # 3 stalkers and 5 zealots vs 3 stalkers and 6 zealots
  <<: *smax_default
  batch_size: 25600
"smax:6h_vs_8z":  # 6 hydralisks vs 8 zealots
  <<: *smax_default
  batch_size: 19200
