#!/usr/bin/env bash
# Experiments 1 and 3 of results/README.md: SAC vs SAC+LEAST on the medium dead-end PointMaze
# (5 seeds), then the Q-only rule (3 seeds), 30k frames each, two jobs at a time (one thread each).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=egl
COMMON=(
  env.name=pointmaze-medium
  collector.total_frames=30000 collector.init_random_frames=2000 collector.frames_per_batch=500
  least.start_frames=10000 least.init_episodes=40
  logger.eval_every=2000 logger.eval_episodes=10 logger.log_every=1 "logger.snapshot_frames=[20000]"
  checkpoint.every=10000 num_threads=1 hydra/launcher=local
)
.venv/bin/python recipes/sac_least.py -m "${COMMON[@]}" seed=0,1,2,3,4 least.enabled=false,true \
  hydra.sweep.dir=results/pointmaze_medium/sac_vs_least
.venv/bin/python recipes/sac_least.py -m "${COMMON[@]}" seed=0,1,2 least.enabled=true least.use_td_weight=false \
  hydra.sweep.dir=results/pointmaze_medium/q_only
