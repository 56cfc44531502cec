# DrQ-v2 + LEAST on DeepMind Control from pixels. `python recipes/drq_least.py env.name=walker-walk` trains
# DrQ-v2 with LEAST for 1M frames; `least.enabled=false` runs vanilla DrQ-v2 from the same script and seed.
# Backbone values are the paper's DrQ-v2 table (tab.5); a `null` is filled from the task's preset
# (torchrl_least/drqv2/presets.py), unless given on the command line.
#
# Units. "frames" are env frames, DrQ-v2's and the paper's unit (agent steps x action repeat, the way TorchRL's
# Atari recipes count them): collector.*, least.start_frames, least.entropy_every, logger.eval_every,
# checkpoint.every. "steps" are agent steps (one per action): env.max_episode_steps and least.early_step (what
# StepCounter and LEAST count), optim.update_every and noise.stddev_duration (DrQ-v2's global_step).
# replay_buffer.size counts transitions.
defaults:
  - least: default               # the shared LEAST settings, config/least/default.yaml; DMC values below
  - override hydra/job_logging: console   # Hydra writes nothing in the run folder (config/hydra/job_logging)
  - _self_

hydra:
  output_subdir: null            # no .hydra/ copy: the run folder's config.yaml is the config the run used

seed: 0                          # seeds torch, numpy, random and the envs
device: cpu                      # networks, losses and sampled batches (cpu, cuda, cuda:1, ...); the env steps on the CPU
resume: auto                     # auto: continue the run folder's run if it holds a checkpoint (a restarted or
                                 # requeued job), else start; a run's log_dir or a checkpoint file; null: always start afresh
num_threads: null                # torch's CPU threads; null: PyTorch's default (one per core). On a shared machine 1 is often
                                 # much faster: a busy core stalls every parallel op of the others

env:
  name: walker-walk              # DOMAIN-TASK: walker-walk, walker-run, walker-stand, quadruped-run, finger-turn_hard, cheetah-run, humanoid-walk, ...
  action_repeat: 2               # physics steps per action (rewards summed); only the last one is rendered
  frame_stack: 3                 # frames stacked along the channels (3 RGB frames: 9 x 84 x 84, uint8)
  image_size: 84                 # rendered height and width
  camera_id: null                # null: the task's (2 for quadruped, as DrQ-v2; 0 otherwise)
  max_episode_steps: null        # L, in agent steps; null: DMC's 1000 env steps / action_repeat (500)
  gl_backend: egl                # MUJOCO_GL when the environment does not set it (egl, osmesa or glfw)

collector:
  total_frames: 1_000_000        # env frames to collect
  init_random_frames: 4000       # DrQ-v2's seed frames: uniform random actions and no update before them
  frames_per_batch: 200          # env frames per collector batch; each is followed by its share of updates

replay_buffer:
  size: null                     # capacity in transitions (one uint8 frame each); null: the task's (1e6; quadruped-run 1e5)
  n_step: null                   # n of the returns; null: the task's (3; walker 1)
  device: cpu                    # where the frames are stored (1e6 frames take 21 GB); batches go to `device`

optim:
  lr: null                       # Adam learning rate of encoder, actor and critic; null: the task's (1e-4; quadruped-run 8e-5)
  batch_size: null               # transitions per update; null: the task's (256; walker 512)
  update_every: 2                # agent steps per update (DrQ-v2's update_every_steps)
  gamma: 0.99                    # discount
  target_update_tau: 0.01        # target critic <- tau * critic + (1 - tau) * target, after each update
  adam_eps: 1.0e-8               # Adam eps (PyTorch's default, as DrQ-v2)
  stddev_clip: 0.3               # clip of the noise of the target and actor-loss actions

network:
  feature_dim: null              # width of the actor's and critic's trunk; null: the task's (50; humanoid 100)
  hidden_dim: 1024               # hidden width of the actor's and critics' MLPs (two layers each)
  aug_pad: 4                     # random-shift augmentation: pad and largest shift, in pixels

noise:                           # exploration: DrQ-v2's scheduled std without LEAST, raised with the stop rate by LEAST
  stddev_init: 1.0               # DrQ-v2's std schedule linear(init, final, duration): sigma* when acting,
  stddev_final: 0.1              #   and the std of the target and actor-loss actions
  stddev_duration: null          # agent steps; null: the task's (500k; humanoid 2M)
  sigma_max: 1.0                 # sigma bar of Eq. noise (the paper gives none for DrQ-v2): the schedule's start
  temperature: 10.0              # slope of sigma in the stop rate
  offset: 5.0                    # stop rate = offset / temperature gives sigma_max / 2

least:                           # overrides of config/least/default.yaml for DMC (docs/design.md §4)
  init_episodes: 250             # K for image tasks
  entropy_gamma: 0.1             # gamma of the entropy-aware resizing for DrQ-v2
  start_frames: null             # env frames before LEAST may cut; null: 0.4 of collector.total_frames (0.4M of 1M)
  entropy_every: 1000            # env frames between two entropy measurements
  early_step: null               # e, in agent steps; null: L / 2 (500 of a DMC episode's 1000 frames, as TD3's)
  noise_window: 50               # m, episodes (a DMC episode is 1000 frames, as a MuJoCo one)

logger:
  backend: csv                   # csv, wandb, tensorboard or none
  mode: offline                  # wandb: offline (no network needed; `wandb sync` later), online or disabled
  project_name: torchrl_least    # wandb project
  group_name: null               # wandb group
  exp_name: null                 # null: drqv2_<env>_<least|vanilla>_seed<seed>
  log_dir: null                  # run folder (logs, checkpoints); null: Hydra's job folder (outputs/<date>/<time>)
  log_every: 10                  # batches between two training-metric logs
  eval_every: 10_000             # env frames between two evaluations (DrQ-v2's); 0: none
  eval_episodes: 10              # deterministic full episodes per evaluation (DrQ-v2's)
  snapshot_frames: []            # frames at which <log_dir>/least_snapshot_<frame>.npz saves Q̂ and TD error of the last
                                 # 100k collected transitions (the report's replay-buffer quadrants), e.g. [200000]

checkpoint:
  every: 100_000                 # env frames between two checkpoints (one is always written at the end); 0: only the end
  keep: 2                        # most recent checkpoints kept
  save_buffer: false             # also save the replay buffer (21 kB per transition); false: a resumed run refills it

resources:                       # what one job asks a cluster for (hydra/launcher=slurm reads these; local runs ignore them)
  cpus: 4                        # cores per job (the env steps on the CPU; torch gets OMP_NUM_THREADS=cpus)
  gpus: 1                        # GPUs per job (DrQ-v2 trains on the GPU: device=cuda)
  time_min: 2880                 # wall-clock limit per job, in minutes (a requeued job resumes: resume=auto)
  mem_gb: 32                     # host memory per job (a 1M-transition replay buffer fits in a few GB)
