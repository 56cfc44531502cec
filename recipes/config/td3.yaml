# TD3 + LEAST. `python recipes/td3_least.py` trains on HalfCheetah-v5 for 1M frames with the paper's
# LEAST defaults; `least.enabled=false` runs vanilla TD3 from the same script and seed.
# Backbone values are TorchRL's SOTA TD3 recipe; `preset=paper` switches to the paper's (Table tab.3).
# A preset never overrides a key given on the command line. A `null` is filled from the task's
# preset (torchrl_least/training/presets.py).
defaults:
  - least: default               # the shared LEAST settings, config/least/default.yaml
  - override hydra/job_logging: console   # Hydra writes nothing in the run folder (config/hydra/job_logging)
  - _self_

hydra:
  output_subdir: null            # no .hydra/ copy: the run folder's config.yaml is the config the run used

seed: 0                          # seeds torch, numpy, random and the envs
device: cpu                      # networks, losses and sampled batches (cpu, cuda, cuda:1, ...); envs step on the CPU
num_threads: 1                   # torch CPU threads; 1: another busy process cannot stall the update (benchmarks/threads.py); null: one per core
preset: sota                     # backbone settings: sota (TorchRL SOTA recipe) or paper (256-128 nets, lr 1e-4/1e-3, batch 128)
resume: auto                     # auto: continue the run folder's run if it holds a checkpoint (a restarted or
                                 # requeued job), else start; a run's log_dir or a checkpoint file; null: always start afresh

env:
  library: gymnasium            # gymnasium (env.name: any id with a Box action space) or dm_control (env.name: domain, env.task: task)
  name: HalfCheetah-v5           # presets: Hopper-v5, Walker2d-v5, HalfCheetah-v5, Ant-v5, Humanoid-v5, pointmaze-{small,medium,large};
                                 # any other task gets the paper's rule-of-thumb defaults, logged in one line
  task: null                     # dm_control only: the domain's task (env.name=cheetah env.task=run)
  max_episode_steps: null        # L, the time limit; null: the task's (1000 MuJoCo and dm_control, 50 small/medium maze, 100 large,
                                 # a gymnasium id's registered limit)
  maze_reward_type: l2           # pointmaze-* only: l2 (-distance, the paper's L2 reward), dense (exp(-distance)) or sparse
  maze_continuing_task: false    # pointmaze-* only: true runs to the time limit instead of terminating at the goal

collector:
  total_frames: 1_000_000        # env frames to collect, summed over the envs
  init_random_frames: 25_000     # warm-up frames with uniform random actions before any update
  frames_per_batch: 1000         # frames per collector batch; each batch is followed by frames_per_batch × utd_ratio updates
  num_envs: 1                    # training envs stepped together (batched, LEAST decides per env)
  env_backend: serial            # num_envs > 1: serial (SerialEnv, one process) or parallel (ParallelEnv, a process per env)

replay_buffer:
  size: null                     # capacity in transitions, preallocated at the first write; null: the task's (1e6; 1e5 mazes)
  device: null                   # where the storage lives; null: `device`

optim:
  utd_ratio: 1.0                 # updates per collected frame
  gamma: null                    # discount; null: the task's (0.99; 0.95 mazes)
  loss_function: l2              # critic loss: l2, l1 or smooth_l1
  fused_loss: auto               # auto: the same losses with fused critic / actor forwards when the networks allow (false: TorchRL's loss module; true: fail if not fusable)
  fused_adam: true               # PyTorch's fused Adam kernel (same update rule, one pass over the parameters)
  precision: fp32                # bf16: autocast the update's network matmuls to bf16 (fp32 weights, optimiser and losses); opt-in, see benchmarks/README.md
  lr: 3.0e-4                     # learning rate of actor and critic unless set below
  actor_lr: null                 # null: optim.lr
  critic_lr: null                # null: optim.lr
  weight_decay: 0.0              # Adam weight decay
  adam_eps: 1.0e-4               # Adam eps (TorchRL's TD3 recipe value)
  batch_size: 256                # transitions per update
  target_update_polyak: 0.995    # target ← polyak · target + (1 − polyak) · online, after each actor update
  policy_update_delay: 2         # critic updates per actor (and target) update
  policy_noise: 0.2              # std of the target-policy smoothing noise
  noise_clip: 0.5                # clip of the target-policy smoothing noise

network:
  hidden_sizes: [256, 256]       # hidden widths of actor and critics
  activation: relu               # relu, tanh, leaky_relu or elu

noise:                           # exploration noise: σ* alone without LEAST, raised with β by LEAST (Eq. noise)
  sigma_min: 0.1                 # σ*, TD3's own Gaussian exploration std
  sigma_max: 0.3                 # σ̄, the schedule's upper bound (paper: 0.25–0.35 for TD3)
  temperature: 10.0              # slope of σ in β
  offset: 5.0                    # β = offset / temperature gives σ̄ / 2

logger:
  backend: csv                   # csv, wandb, tensorboard or none
  mode: offline                  # wandb: offline (no network needed; `wandb sync` later), online or disabled
  project_name: torchrl_least    # wandb project
  group_name: null               # wandb group
  exp_name: null                 # null: <algo>_<env>_<least|vanilla>_seed<seed>
  log_dir: null                  # run folder (logs, checkpoints); null: Hydra's job folder (outputs/<date>/<time>)
  log_every: 10                  # batches between two training-metric logs
  eval_every: 25_000             # frames between two evaluations; 0: none
  eval_episodes: 5               # deterministic full episodes per evaluation
  snapshot_frames: []            # frames at which <log_dir>/least_snapshot_<frame>.npz saves Q̂ and TD error of the last
                                 # 100k collected transitions (the report's replay-buffer quadrants), e.g. [200000]

checkpoint:
  every: 100_000                 # frames between two checkpoints (one is always written at the end); 0: only the end
  keep: 1                        # most recent checkpoints kept (each holds the replay buffer: the latest is enough, writes are atomic)
  save_buffer: true              # also save the replay buffer (its whole storage), so a resume is exact; false: a resumed run refills it (logged, and noted in resumes.csv)

compile:
  compile: false                 # torch.compile the update step
  compile_mode: null             # torch.compile mode; null: reduce-overhead (default with cudagraphs)
  cudagraphs: false              # CUDA-graph the update step (device=cuda only)

resources:                       # what one job asks a cluster for (hydra/launcher=slurm reads these; local runs ignore them)
  cpus: 4                        # cores per job (the env steps on the CPU; torch gets OMP_NUM_THREADS=cpus)
  gpus: 0                        # GPUs per job (1 with device=cuda)
  time_min: 2880                 # wall-clock limit per job, in minutes (a requeued job resumes: resume=auto)
  mem_gb: 32                     # host memory per job (a 1M-transition replay buffer fits in a few GB)
