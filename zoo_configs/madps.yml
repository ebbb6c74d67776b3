# MADPS: starts from independent copies (sharing: nps, init: same) and, every 200k agent-steps after a 200k warmup,
# measures MAPD on the last 100 env steps of every slot (1000 pooled observations, the paper's CVAE) and fuses /
# divides copies with epsilon1 = 1.0 (epsilon2 = 2.0, epsilon0 = 0.5). See BENCHMARKS.md, "Sharing methods compared",
# for the sweep that chose these values.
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
  init: same
  sharing: nps
  callback:
    - sb3_mapd.MADPSCallback:
        epsilon: 1.0
        every: 200000
        warmup: 200000
        mapd_kwargs: {window: 100, n_samples: 1000}
  policy_kwargs: "dict(shallow_arch=[64, 64], deep_arch=[64], critic_arch=[64, 64])"

15a_3c: *default
15a_3c_shuffle: *default

# 30 agents: the same per-agent experience before and between rounds as with 15 agents (200k agent-steps / 15
# = 400k / 30): a round measures policies only once each agent has acted as often as in the 15-agent scenarios.
thirty_agents: &thirty_agents
  <<: *default
  n_timesteps: !!float 4e6
  callback:
    - sb3_mapd.MADPSCallback:
        epsilon: 1.0
        every: 400000
        warmup: 400000
        mapd_kwargs: {window: 100, n_samples: 1000}

30a_3c: *thirty_agents
30a_5c: *thirty_agents
30a_5c_super: *thirty_agents
30a_3c_shuffle: *thirty_agents
