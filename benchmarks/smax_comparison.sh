#!/usr/bin/env bash
# The sharing comparison on SMAX (issue 34, §6 on SMAC-family maps): NPS, FPS, FPS-id, SePS and MADPS, 3 seeds each,
# with the SMAX zoo entry (`smax_default`: JaxMARL-IPPO-like settings, one setting for every map), at 3M env steps
# per run on smax:2s3z (5 agents: 15M timesteps), smax:6h_vs_8z (6 agents: 18M) and smax:3s5z_vs_3s6z (8 agents:
# 24M; set HARD_ENV_STEPS for more), win rate of 32 deterministic evaluation episodes. Two runs at a time, one torch
# thread and one JAX thread each; then FPS with MAPPO's centralised critic on smax:3s5z_vs_3s6z. Finished runs are
# cached under $OUT/<scenario>/runs: run this again to continue after a stop (a killed run resumes from its last
# resume point). Then every scenario's report is written from its cached runs, and the cross-scenario summary of the
# five methods.
#
# The records of the earlier SMAX configs are in benchmarks/results/smax_sharing; the cache does not tell configs
# apart, so these runs have their own $OUT.
#
#   bash benchmarks/smax_comparison.sh
#   OUT=benchmarks/results/smax_ippo_other_cpu HARD_ENV_STEPS=5000000 bash benchmarks/smax_comparison.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-.venv/bin/python}
OUT=${OUT:-benchmarks/results/smax_ippo}
ENV_STEPS=${ENV_STEPS:-3000000}
HARD_ENV_STEPS=${HARD_ENV_STEPS:-3000000}
SEEDS=${SEEDS:-3}
METHODS=(nps fps fps_id seps madps)
export SB3_MAPD_JAX_THREADS=1 OMP_NUM_THREADS=1
run() { "$PYTHON" benchmarks/compare_sharing.py --jobs 2 --eval-episodes 32 --out "$OUT" "$@"; }
# map, agents, env steps: the budget in timesteps is env steps x agents
for spec in "smax:2s3z 5 $ENV_STEPS" "smax:6h_vs_8z 6 $ENV_STEPS" "smax:3s5z_vs_3s6z 8 $HARD_ENV_STEPS"; do
    read -r scenario agents steps <<<"$spec"
    run --scenarios "$scenario" --seeds "$SEEDS" --methods "${METHODS[@]}" --timesteps $((steps * agents))
done
# FPS with MAPPO's centralised critic (the world state and the agent's one-hot id), on the hard map only
CENTRALISED="fps[centralised_critic=true]"
run --scenarios smax:3s5z_vs_3s6z --seeds "$SEEDS" --methods "$CENTRALISED" --timesteps $((HARD_ENV_STEPS * 8))
MAPS=(smax:2s3z smax:6h_vs_8z smax:3s5z_vs_3s6z)
run --report --scenarios "${MAPS[@]}" --methods "${METHODS[@]}" "$CENTRALISED"
run --summary --scenarios "${MAPS[@]}" --methods "${METHODS[@]}"
