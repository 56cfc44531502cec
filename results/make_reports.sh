#!/usr/bin/env bash
# Rebuilds every report and stop-rule table of results/README.md from the committed run folders
# (seconds; no training). Each report groups what sits under its folder: on Hopper, vanilla TD3,
# TD3+LEAST with the band rule and the first version's column rule side by side.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
report() { if [[ -d $1 ]]; then $PY -m torchrl_least.report "$1" --out "$1/report" | grep -v "figure"; fi; }
report results/hopper_td3
# HalfCheetah's report waits until every run folder there is finished (a report of runs cut
# mid-way compares unequal budgets); it covers the seeds finished so far.
all_done() { local run; for run in "$1"/*_seed*/; do [[ -e $run/DONE ]] || return 1; done; }
if all_done results/halfcheetah_td3; then report results/halfcheetah_td3; fi
report results/pointmaze_medium
report results/pointmaze_budget
# The small maze (SAC vs SAC+LEAST, band) and Walker2d: finished run folders only, as above.
if all_done results/pointmaze_small; then report results/pointmaze_small; fi
if [[ -d results/walker2d_td3 ]] && all_done results/walker2d_td3; then report results/walker2d_td3; fi
{
  echo "# Hopper-v5: the stop rule replayed on each run's reflection set at LEAST's start"
  echo
  echo "Built by \`results/make_reports.sh\` (\`results/diagnose_stop_rule.py\`)."
  echo
  echo "## The band-rule runs (results/hopper_td3/band)"
  echo
  $PY results/diagnose_stop_rule.py results/hopper_td3/band/least_seed*
  echo
  echo "## The first version's runs (clip=column, results/hopper_td3/seeds_0_1_2/{1,3,5})"
  echo
  $PY results/diagnose_stop_rule.py results/hopper_td3/seeds_0_1_2/{1,3,5}
} > results/hopper_td3/stop_rule_diagnosis.md
echo "[make_reports] wrote results/hopper_td3/stop_rule_diagnosis.md"
if all_done results/halfcheetah_td3; then
  $PY results/diagnose_stop_rule.py results/halfcheetah_td3/least_seed* > results/halfcheetah_td3/stop_rule_diagnosis.md
fi
if [[ -d results/walker2d_td3 ]] && all_done results/walker2d_td3; then
  $PY results/diagnose_stop_rule.py results/walker2d_td3/least_seed* > results/walker2d_td3/stop_rule_diagnosis.md
fi
if all_done results/pointmaze_small; then
  $PY results/diagnose_stop_rule.py results/pointmaze_small/least_seed* > results/pointmaze_small/stop_rule_diagnosis.md
  # Q̂ against the step's median in the start and end sets (the end set is exported once from the last checkpoint)
  $PY results/maze_trap_analysis.py results/pointmaze_small/least_seed* > results/pointmaze_small/trap_analysis.md
fi
# The per-seed tables (§3d, §4): every seed whose vanilla and LEAST runs are both finished.
$PY results/maze_seeds.py results/pointmaze_small --write
if [[ -d results/walker2d_td3 ]]; then
  $PY results/mujoco_seeds.py results/walker2d_td3 --write walker2d-seeds
  # Walker2d's 2 x 2: the four arms over the seeds that have all four finished, and their curves
  $PY results/walker2d_arms.py results/walker2d_td3 --write walker2d-arms --figure results/walker2d_td3/arms.png
fi
# The diagnosis run (maze-early: LEAST from 8k on a seed outside 0-4): its report and its sets' ratios.
if [[ -d results/pointmaze_small_early ]] && all_done results/pointmaze_small_early; then
  report results/pointmaze_small_early
  $PY results/maze_trap_analysis.py results/pointmaze_small_early/least_seed* > results/pointmaze_small_early/trap_analysis.md
fi
# The verdict table that opens results/README.md (results/verdict.py: its rule is in its docstring).
$PY results/verdict.py --write
