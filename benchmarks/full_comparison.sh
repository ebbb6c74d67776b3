#!/usr/bin/env bash
# The sharing comparison of RESULTS.md, "Sharing methods compared (§6)": the six colored spread scenarios x {NPS, FPS,
# FPS-id, SePS, MADPS} at the zoo configs' budgets (2M timesteps with 15 agents, 4M with 30), 10 seeds for SePS and
# MADPS and 5 for the others on the 15-agent scenarios (6 and 3 on the 30-agent ones), and the MADPS variants of its
# table (other starts on 15a_3c, the paper's rule and SePS's clusters in every group on 15a_3c and 30a_5c_super).
# Two runs at a time, one torch thread each. Finished runs are cached under $OUT/<scenario>/runs: run this again to
# continue after a stop. Then every scenario's report is written from all its cached runs, the cross-scenario
# summary and performance profiles from the five methods, and RESULTS.md from the summaries. Each run is scored by
# 160 deterministic evaluation episodes (docs/decisions.md, "Evaluation episodes"); the committed records of the
# six predate that and hold 32 (EVAL_EPISODES=32 reads them back as they are).
#
#   OUT=benchmarks/results/sharing_other_cpu bash benchmarks/full_comparison.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-.venv/bin/python}
OUT=${OUT:-benchmarks/results/sharing}
EVAL_EPISODES=${EVAL_EPISODES:-160}
BASE=(nps fps fps_id)
CONFIG=(seps madps)
SIX=(15a_3c 15a_3c_shuffle 30a_3c 30a_5c 30a_5c_super 30a_3c_shuffle)
run() { "$PYTHON" benchmarks/compare_sharing.py --jobs 2 --eval-episodes "$EVAL_EPISODES" --out "$OUT" "$@"; }
for scenario in 15a_3c 15a_3c_shuffle; do
    run --scenarios "$scenario" --seeds 5 --methods "${BASE[@]}"
    run --scenarios "$scenario" --seeds 10 --methods "${CONFIG[@]}"
done
for scenario in 30a_3c 30a_5c 30a_5c_super 30a_3c_shuffle; do
    run --scenarios "$scenario" --seeds 3 --methods "${BASE[@]}"
    run --scenarios "$scenario" --seeds 6 --methods "${CONFIG[@]}"
done
# the variants: the paper's rule and SePS's clusters in every group; on 15a_3c also the paper's start (the model's
# sharing: madps), independent copies and full sharing (every start the paper allows), each from the model's start
run --scenarios 15a_3c --seeds 5 --methods "madps[rule=paper]" "madps[start=seps]"
run --scenarios 30a_5c_super --seeds 3 --methods "madps[rule=paper]" "madps[start=seps]"
run --scenarios 15a_3c --seeds 3 --methods "madps[start=model]" "madps[start=model,sharing=nps]" "madps[start=model,sharing=fps]"
run --report --scenarios "${SIX[@]}" --methods "${BASE[@]}" "${CONFIG[@]}"
run --summary --scenarios "${SIX[@]}" --methods "${BASE[@]}" "${CONFIG[@]}"
"$PYTHON" -m sb3_mapd results
