# MADPS: one setting for every scenario. Training starts from independent copies (start sharing `nps`, init `identical`);
# after a warmup of 25,000 env steps and then every 12,500 env steps (agent-steps per agent: the same experience per
# agent whatever the number of agents; 375k / 187.5k agent-steps with 15 agents, 750k / 375k with 30), a round
# measures MAPD on the last 100 env steps of every slot (1000 pooled observations, the paper's CVAE trained for a
# fixed 1500 Adam steps) and fuses / divides copies with epsilon1 = 1.5 (epsilon2 = 3.0, epsilon0 = 1.5) under the
# layerwise rule. The interval doubles after each round that changes nothing (up to 50,000 env steps) and returns to
# 12,500 after a change. BENCHMARKS.md, "MAPD distance scale over training", has the measurements behind these values.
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
  sharing: nps  # the start of MADPS: independent copies
  callback:
    - sb3_mapd.MADPSCallback:
        epsilon1: 1.5
        rule: layerwise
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
