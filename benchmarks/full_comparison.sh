#!/usr/bin/env bash
# The full sharing comparison (§6): six scenarios x {NPS, FPS, FPS-id, SePS, MADPS} at the zoo configs' budgets
# (2M agent-steps with 15 agents, 4M with 30), 5 seeds on the 15-agent scenarios and 3 on the others, plus MADPS with
# the paper's rule and MADPS from SePS groups on 15a_3c and 30a_5c_super, and MADPS from the paper's start and from
# full sharing on 15a_3c. Two runs at a time, one torch thread each.
# Finished runs are cached under benchmarks/results/sharing/<scenario>/runs: run this again to continue after a stop.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-.venv/bin/python}
OUT=${OUT:-benchmarks/results/sharing}
BASE=(nps fps fps_id seps madps)
EXTRA=("madps[rule=paper]" "madps[sharing=seps]")
run() { "$PYTHON" benchmarks/compare_sharing.py --jobs 2 --out "$OUT" "$@"; }
run --scenarios 15a_3c --seeds 5 --methods "${BASE[@]}" "${EXTRA[@]}"
run --scenarios 30a_5c_super --seeds 3 --methods "${BASE[@]}" "${EXTRA[@]}"
run --scenarios 15a_3c_shuffle --seeds 5 --methods "${BASE[@]}"
for scenario in 30a_3c 30a_5c 30a_3c_shuffle; do
    run --scenarios "$scenario" --seeds 3 --methods "${BASE[@]}"
done
# every start the paper allows, on 15a_3c: independent (above), the paper's (shallow shared, deep independent),
# fully shared, SePS clusters (above)
run --scenarios 15a_3c --seeds 3 --methods "madps[sharing=madps]" "madps[sharing=fps]"
run --summary --scenarios 15a_3c 15a_3c_shuffle 30a_3c 30a_5c 30a_5c_super 30a_3c_shuffle --methods "${BASE[@]}"
