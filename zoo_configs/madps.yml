# MADPS: one setting for every scenario. Training starts from the paper's start within SePS's clusters
# (`sharing: seps_shallow`: one shallow copy per cluster of the SePS callback of seps.yml, set before the first update
# after 200 random-action env steps per slot not counted in the budget; one deep and one critic copy per agent).
# `sharing: seps` starts from SePS's clusters in every group instead, `sharing: nps` from independent copies,
# `sharing: madps` from the paper's start (shallow shared, deep independent). After a warmup of 25,000 env steps and
# then every 12,500 env steps (agent-steps per agent: the same experience per agent whatever the number of agents;
# 375k / 187.5k agent-steps with 15 agents, 750k / 375k with 30), a round measures MAPD on the last 100 env steps of
# every slot (1000 pooled observations, the paper's CVAE trained for a fixed 1500 Adam steps) and fuses / divides copies
# with epsilon1 = 1.5 (epsilon2 = 3.0, epsilon0 = 1.5) under the clusters rule: the layerwise rule (which re-homes an
# agent that has no copy mate closer than the fusion threshold) plus the division of a shallow copy whose agents form
# two or more clusters at epsilon1; `rule: layerwise` is the rule without that division. The interval doubles after
# each round that changes nothing (up to 50,000 env steps) and returns to 12,500 after a change. BENCHMARKS.md, "MAPD
# distance scale over training", has the measurements behind these values, and "The paper's start within SePS's
# clusters" and "Re-homing an agent without a close copy mate" why the start is this one: agents of one SePS cluster
# differ through their deep copies, so MAPD between them is not 0 and a cluster holding two kinds of agents can be
# taken apart (with the authors' observation, `landmark_distance_obs: own`, SePS mixes the colors in most clusters and
# this start still ends with exactly the colors, BENCHMARKS.md). "Dividing a copy that holds two jobs" says why the
# rule is the clusters rule: SePS can put two whole colors into one cluster at distances between the thresholds.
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
  sharing: seps_shallow  # the start of MADPS: the paper's start within SePS's clusters
  callback: &madps_callback
    - sb3_mapd.MADPSCallback:
        epsilon1: 1.5
        rule: clusters
        every: 12500
        warmup: 25000
        backoff: 2
        max_every: 50000
        unit: env_steps
        mapd_kwargs: {window: 100, n_samples: 1000}
  policy_kwargs: "dict(shallow_arch=[64, 64], deep_arch=[64], critic_arch=[64, 64])"

15a_3c: *default
15a_3c_shuffle: *default
thirty_agents: &thirty_agents
  <<: *default
  n_timesteps: !!float 4e6
30a_3c: *thirty_agents
30a_5c: *thirty_agents
30a_5c_super: *thirty_agents
30a_3c_shuffle: *thirty_agents

# SMAX maps (JaxMARL's StarCraft micromanagement, `--env smax:<map>`, pip install sb3_mapd[smax]). The hyper-parameters
# are those of MAPPO on SMAC (Yu et al. 2022, "The Surprising Effectiveness of PPO in Cooperative Multi-Agent Games",
# and the SMAC scripts of its code, marlbenchmark/on-policy), not tuned here: learning rate 5e-4, gamma 0.99,
# gae_lambda 0.95, clip 0.2, entropy 0.01, value-loss coefficient 1, gradient norm 10, 64-unit layers, 5 epochs
# (MAPPO's value on the hard maps; one value for all maps here) on one minibatch, the whole rollout (batch_size =
# n_envs x n_steps x agents), and 3200 env steps per update (MAPPO: 8 envs x 400 steps; here 32 copies x 100 steps, as
# the batched JAX env makes copies cheap). SMAX's own time limit (max_steps 100) is kept.
# Budget: SMAC papers train 10M env steps (80M agent-steps on 3s5z_vs_3s6z). For a CPU these configs train 2M env
# steps (n_timesteps = 2M x the number of agents); 3m is usually solved well within that in the SMAC literature, the
# hard maps 3s5z_vs_3s6z and 6h_vs_8z are not expected to reach the literature's win rates. Pass --n-timesteps for more.
# MADPS: the start and the callback of `default` above, unchanged (one setting for every scenario and map).
smax_default: &smax_default
  n_envs: 32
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
  sharing: seps_shallow  # the start of MADPS, as on the spread scenarios
  callback: *madps_callback
  policy_kwargs: "dict(shallow_arch=[64, 64], deep_arch=[64], critic_arch=[64, 64])"

"smax:3m":  # 3 marines vs 3 marines
  <<: *smax_default
  n_timesteps: !!float 6e6
  batch_size: 9600
"smax:3s5z_vs_3s6z":  # 3 stalkers and 5 zealots vs 3 stalkers and 6 zealots
  <<: *smax_default
  n_timesteps: !!float 16e6
  batch_size: 25600
"smax:6h_vs_8z":  # 6 hydralisks vs 8 zealots
  <<: *smax_default
  n_timesteps: !!float 12e6
  batch_size: 19200
