#!/usr/bin/env bash
# The band-rule experiments of results/README.md, one run per call, resumable:
#   results/run_band.sh EXPERIMENT AGENT SEED
#     EXPERIMENT: hopper (TD3, Hopper-v5, 300k frames, LEAST from 100k: the first runs' settings)
#                 halfcheetah (TD3, HalfCheetah-v5, 300k frames, LEAST from 75k: the paper's quarter)
#                 walker2d (TD3, Walker2d-v5, Hopper's settings)
#                 maze (SAC, the small dead-end PointMaze, 200k frames, LEAST from 40k, K = 150)
#                 maze-early (the same maze, 40k frames, LEAST from 8k: the trial that cut right after
#                   its start and then stopped, rerun on a seed outside 0-4 to keep its sets; a diagnosis)
#     AGENT: least | vanilla          SEED: 0, 1, 2, ...
#            cuts (LEAST cuts, sigma stays sigma*: noise.sigma_max = sigma_min) | noise (shadow: the
#            would-cuts drive the noise schedule, nothing is cut): the 2 x 2 arms, walker2d only
# The run goes to results/<experiment dir>/<agent>_seed<SEED>. Called again after a crash or the end
# of a session, it continues from the run's latest checkpoint; a finished run (its DONE file) is
# skipped. Checkpoints (replay buffer included) are large and not committed: they live under
# ${LEAST_CHECKPOINTS:-$HOME/.cache/torchrl_least/checkpoints}, linked from the run folder.
set -euo pipefail
# The queue runs a private copy of this script (editing a script under a running bash corrupts the
# job: bash reads it as it goes), so the repository comes from LEAST_REPO when it is set.
cd "${LEAST_REPO:-$(dirname "$0")/..}"
export MUJOCO_GL=egl
EXPERIMENT=${1:?usage: results/run_band.sh hopper|halfcheetah|walker2d|maze|maze-early least|vanilla SEED}
AGENT=${2:?usage: results/run_band.sh EXPERIMENT least|vanilla SEED}
SEED=${3:?usage: results/run_band.sh EXPERIMENT AGENT SEED}
ARM=()
case "$AGENT" in
  least) ENABLED=true ;;
  vanilla) ENABLED=false ;;
  cuts) ENABLED=true ARM=(noise.sigma_max=0.1) ;;
  noise) ENABLED=true ARM=(least.noise_only=true) ;;
  *) echo "AGENT must be least, vanilla, cuts or noise" >&2; exit 2 ;;
esac
if [[ $AGENT == cuts || $AGENT == noise ]] && [[ $EXPERIMENT != walker2d ]]; then
  echo "AGENT $AGENT is one of Walker2d's 2 x 2 arms: use EXPERIMENT walker2d" >&2; exit 2
fi
COMMON=(num_threads=1 checkpoint.save_buffer=true "seed=$SEED" "least.enabled=$ENABLED" "${ARM[@]}")
case "$EXPERIMENT" in
  hopper)
    DIR=results/hopper_td3/band RECIPE=recipes/td3_least.py
    ARGS=(env.name=Hopper-v5 collector.total_frames=300000 least.start_frames=100000
          logger.eval_every=20000 logger.eval_episodes=5 "logger.snapshot_frames=[200000]" checkpoint.every=25000) ;;
  halfcheetah)
    DIR=results/halfcheetah_td3 RECIPE=recipes/td3_least.py
    ARGS=(env.name=HalfCheetah-v5 collector.total_frames=300000 least.start_frames=75000
          logger.eval_every=20000 logger.eval_episodes=5 "logger.snapshot_frames=[200000]" checkpoint.every=25000) ;;
  walker2d)
    # Hopper's settings exactly (issue: Walker2d is one of the paper's two clearest MuJoCo gains)
    DIR=results/walker2d_td3 RECIPE=recipes/td3_least.py
    ARGS=(env.name=Walker2d-v5 collector.total_frames=300000 least.start_frames=100000
          logger.eval_every=20000 logger.eval_episodes=5 "logger.snapshot_frames=[200000]" checkpoint.every=25000) ;;
  maze)
    # The small dead-end maze as it is (7 x 7, 50-step episodes, L2 reward, gamma 0.95, replay 1e5),
    # 200k frames, LEAST (band) from 40k (20 %), K = 150; warm-up and batches as the budget search's run.
    DIR=results/pointmaze_small RECIPE=recipes/sac_least.py
    ARGS=(env.name=pointmaze-small collector.total_frames=200000 collector.init_random_frames=2000
          collector.frames_per_batch=500 least.start_frames=40000 least.init_episodes=150
          logger.eval_every=5000 logger.eval_episodes=10 logger.log_every=2 "logger.snapshot_frames=[200000]"
          checkpoint.every=10000) ;;
  maze-early)
    # Why the rule stops cutting: the maze run's settings, but 40k frames and LEAST from 8k (20 %).
    DIR=results/pointmaze_small_early RECIPE=recipes/sac_least.py
    ARGS=(env.name=pointmaze-small collector.total_frames=40000 collector.init_random_frames=2000
          collector.frames_per_batch=500 least.start_frames=8000 least.init_episodes=150
          logger.eval_every=5000 logger.eval_episodes=10 logger.log_every=2 checkpoint.every=10000) ;;
  *) echo "EXPERIMENT must be hopper, halfcheetah, walker2d, maze or maze-early" >&2; exit 2 ;;
esac
RUN=$DIR/${AGENT}_seed$SEED
if [[ -e $RUN/DONE ]]; then echo "[run_band] $RUN is done"; exit 0; fi
mkdir -p "$RUN"
# Floating-point results differ between CPU types: every arm of a seed must run on one. The model
# name alone does not tell them apart ("AMD EPYC" is AVX2-only on some hosts, AVX-512 on others), so
# the benchmarks' CPU type (name, family, model, vector extensions) is what cpu.txt records.
CPU=$(.venv/bin/python -c 'import sys; sys.path.insert(0, "benchmarks"); from throughput import cpu_model; print(cpu_model())')
if [[ -s $RUN/cpu.txt ]] && ! grep -qxF "$CPU" "$RUN/cpu.txt"; then
  echo "[run_band] $RUN started on '$(head -1 "$RUN/cpu.txt")', this machine is '$CPU': not resuming here" >&2
  exit 3
fi
echo "$CPU" > "$RUN/cpu.txt"
exec 9> "$RUN/.lock"  # two queues never run the same job
if ! flock -n 9; then echo "[run_band] $RUN is running elsewhere"; exit 0; fi
STORE=${LEAST_CHECKPOINTS:-$HOME/.cache/torchrl_least/checkpoints}/$RUN
mkdir -p "$STORE"
[[ -L $RUN/checkpoints ]] || ln -s "$STORE" "$RUN/checkpoints"
if compgen -G "$RUN/checkpoints/ckpt_*.pt" > /dev/null; then
  echo "[run_band] resuming $RUN"
  .venv/bin/python "$RECIPE" resume="$RUN" hydra.run.dir="$RUN"
else
  # No checkpoint (a first start, or a machine that lost them): start clean, never on top of old logs.
  find "$RUN" -mindepth 1 -maxdepth 1 ! -name checkpoints ! -name .lock ! -name cpu.txt -exec rm -rf {} +
  .venv/bin/python "$RECIPE" "${ARGS[@]}" "${COMMON[@]}" logger.log_dir="$RUN" hydra.run.dir="$RUN"
fi
# The saved config holds the run folder as an absolute path: keep it relative to the repository.
sed -i "s|$PWD/||g" "$RUN/config.yaml"
date -u +%FT%TZ > "$RUN/DONE"
