#!/usr/bin/env bash
# Runs the band-rule experiments two at a time (one thread each), in order, skipping finished runs
# and resuming interrupted ones: start it again after a session's end and it picks up where it was.
#   nohup results/run_band_queue.sh > results/band_queue.log 2>&1 &
# Jobs are "EXPERIMENT AGENT SEED" lines (QUEUE="..." QUEUE_SET=1 replaces the list); the default
# queue is the maze's and Walker2d's runs (below).
set -uo pipefail
# The whole script is one block that bash parses before it runs anything, and the jobs run a copy of
# run_band.sh and of the committed code: editing either file, or the package, while a queue runs
# can no longer change what the queue does (uncommitted changes are not run: commit them first).
{
cd "$(dirname "$0")/.."
# The jobs run a frozen copy of the committed code (HEAD when the queue starts), with the results
# folder and .venv linked in: a job that starts hours later runs the same code as the first, and
# editing the working tree meanwhile cannot reach it (a job imports the package when it starts).
SNAPSHOT=$(mktemp -d)
git archive HEAD | tar -x -C "$SNAPSHOT"
rm -rf "$SNAPSHOT/results"
ln -s "$PWD/results" "$SNAPSHOT/results"
ln -s "$PWD/.venv" "$SNAPSHOT/.venv"
export LEAST_REPO=$SNAPSHOT PYTHONPATH=$SNAPSHOT
echo "[queue] $(date -u +%T) code: $(git rev-parse --short HEAD)"
RUNNER=$(mktemp)
cp results/run_band.sh "$RUNNER"
trap 'rm -f "$RUNNER"; rm -rf "$SNAPSHOT"' EXIT
JOBS=${JOBS:-2}
# The default queue: the maze's five pairs, then Walker2d's three (finished runs are skipped, so the
# earlier Hopper and HalfCheetah runs are not listed). A pair (vanilla and LEAST of one seed) runs side by side.
if [[ -z ${QUEUE_SET:-} ]]; then
  QUEUE=""
  for seed in 0 1 2 3 4; do QUEUE+="maze vanilla $seed"$'\n'"maze least $seed"$'\n'; done
  for seed in 0 1 2; do QUEUE+="walker2d vanilla $seed"$'\n'"walker2d least $seed"$'\n'; done
fi
while read -r experiment agent seed; do
  [[ -z $experiment ]] && continue
  while (( $(jobs -rp | wc -l) >= JOBS )); do wait -n; done
  mkdir -p results/logs
  echo "[queue] $(date -u +%T) start $experiment $agent $seed"
  bash "$RUNNER" "$experiment" "$agent" "$seed" >> "results/logs/${experiment}_${agent}_${seed}.log" 2>&1 &
done <<< "$QUEUE"
wait
echo "[queue] $(date -u +%T) all done"
exit
}
