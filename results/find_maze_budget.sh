#!/usr/bin/env bash
# Experiment 1, step 1 (results/README.md): with one vanilla SAC seed, find a budget at which SAC
# reaches the goal of a dead-end PointMaze in some evaluation episodes (30k frames was too short).
# One long run per maze size, 10 evaluation episodes every 5,000 frames; the first frame with
# eval/success > 0 is the budget the 5-seed comparison then uses.
#   results/find_maze_budget.sh small          # or medium; ~1.6 h per 200k frames on one core
# Resumable: run the same command again after a crash or a session's end and it continues from
# the run's latest checkpoint (every 10k frames, replay buffer included, kept under
# ${LEAST_CHECKPOINTS:-$HOME/.cache/torchrl_least/checkpoints}).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=egl
SIZE=${1:?usage: results/find_maze_budget.sh small|medium [TOTAL_FRAMES]}
TOTAL=${2:-200000}
RUN=results/pointmaze_budget/${SIZE}_vanilla_seed0
# Checkpoints (replay buffer included) are not committed: they live outside the tree, linked from the run.
STORE=${LEAST_CHECKPOINTS:-$HOME/.cache/torchrl_least/checkpoints}/$RUN
mkdir -p "$RUN" "$STORE"
[[ -L $RUN/checkpoints ]] || ln -s "$STORE" "$RUN/checkpoints"
if compgen -G "$RUN/checkpoints/ckpt_*.pt" > /dev/null; then
  exec .venv/bin/python recipes/sac_least.py resume="$RUN" collector.total_frames="$TOTAL"
fi
# No checkpoint (a first start, or a machine that lost them): start clean, never on top of old logs.
find "$RUN" -mindepth 1 -maxdepth 1 ! -name checkpoints -exec rm -rf {} +
exec .venv/bin/python recipes/sac_least.py \
  env.name=pointmaze-"$SIZE" least.enabled=false seed=0 num_threads=1 \
  collector.total_frames="$TOTAL" collector.init_random_frames=2000 collector.frames_per_batch=500 \
  logger.eval_every=5000 logger.eval_episodes=10 logger.log_every=2 \
  checkpoint.every=10000 checkpoint.save_buffer=true \
  logger.log_dir="$RUN" hydra.run.dir="$RUN"
