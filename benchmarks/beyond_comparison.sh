#!/usr/bin/env bash
# The comparison of RESULTS.md, "Colored spread beyond the paper": NPS, SePS and MADPS on three colored spread
# scenarios that no zoo config names (20a_4c, 24a_4c_super, 18a_3c_shuffle), 3 seeds each, every method with its
# config's `default` entry and the budget scaled to the number of agents (2M timesteps per 15 agents), scored by 160
# deterministic evaluation episodes (docs/decisions.md, "Evaluation episodes"). Two runs at a time, one torch thread
# each. Finished runs are cached under $OUT/<scenario>/runs (run this again to continue after a stop); a cached run
# evaluated with other episodes is evaluated again from its model under runs/compare_sharing, if it is there.
#
#   bash benchmarks/beyond_comparison.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-.venv/bin/python}
OUT=${OUT:-benchmarks/results/sharing_beyond}
EVAL_EPISODES=${EVAL_EPISODES:-160}
SCENARIOS=(20a_4c 24a_4c_super 18a_3c_shuffle)
METHODS=(nps seps madps)
run() { "$PYTHON" benchmarks/compare_sharing.py --jobs 2 --eval-episodes "$EVAL_EPISODES" --out "$OUT" "$@"; }
for scenario in "${SCENARIOS[@]}"; do
    run --scenarios "$scenario" --seeds 3 --methods "${METHODS[@]}"
done
run --report --scenarios "${SCENARIOS[@]}" --methods "${METHODS[@]}"
run --summary --scenarios "${SCENARIOS[@]}" --methods "${METHODS[@]}"
"$PYTHON" -m sb3_mapd results
