#!/usr/bin/env bash
# Experiment 2 of results/README.md: TD3 vs TD3+LEAST on Hopper-v5, 300k frames, LEAST's start at
# 100k, two jobs at a time (one thread each). One multirun per seed list, each in its own folder:
#   results/run_hopper.sh 0,1,2    # the three seeds of results/README.md (~2.5 h)
#   results/run_hopper.sh 0        # or one seed at a time
# A job cut off (session end, crash) continues from its last checkpoint (every 25k frames, replay
# buffer included, so the resumed run trains on the same data it would have had):
#   .venv/bin/python recipes/td3_least.py resume=results/hopper_td3/seeds_0_1_2/<job>
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=egl
SEEDS=${1:?usage: results/run_hopper.sh SEEDS (e.g. 0 or 1,2)}
.venv/bin/python recipes/td3_least.py -m hydra/launcher=local \
  env.name=Hopper-v5 collector.total_frames=300000 least.start_frames=100000 \
  logger.eval_every=20000 logger.eval_episodes=5 "logger.snapshot_frames=[200000]" \
  checkpoint.every=25000 checkpoint.save_buffer=true num_threads=1 \
  seed="$SEEDS" least.enabled=false,true hydra.sweep.dir="results/hopper_td3/seeds_${SEEDS//,/_}"
