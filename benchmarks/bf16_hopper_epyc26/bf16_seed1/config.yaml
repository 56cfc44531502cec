least:
  enabled: false
  start_frames: 60000
  init_episodes: 150
  max_episodes: null
  omega_scale: 0.5
  statistic: median
  use_td_weight: true
  clip: band
  omega_band:
  - 0.25
  - 0.75
  q_reduction: min
  entropy_gamma: 0.05
  entropy_every: 1000
  resize_step: 10
  entropy_baseline: null
  entropy_bins: 32
  noise_window: 50
  early_step: 500
  noise_only: false
seed: 1
device: cpu
num_threads: 1
preset: sota
resume: null
env:
  library: gymnasium
  name: Hopper-v5
  task: null
  max_episode_steps: 1000
  maze_reward_type: l2
  maze_continuing_task: false
collector:
  total_frames: 100000
  init_random_frames: 25000
  frames_per_batch: 1000
  num_envs: 1
  env_backend: serial
replay_buffer:
  size: 1000000
  device: cpu
optim:
  utd_ratio: 1.0
  gamma: 0.99
  loss_function: l2
  fused_loss: auto
  fused_adam: true
  precision: bf16
  lr: 0.0003
  actor_lr: 0.0003
  critic_lr: 0.0003
  weight_decay: 0.0
  adam_eps: 0.0001
  batch_size: 256
  target_update_polyak: 0.995
  policy_update_delay: 2
  policy_noise: 0.2
  noise_clip: 0.5
network:
  hidden_sizes:
  - 256
  - 256
  activation: relu
noise:
  sigma_min: 0.1
  sigma_max: 0.3
  temperature: 10.0
  offset: 5.0
logger:
  backend: csv
  mode: offline
  project_name: torchrl_least
  group_name: null
  exp_name: td3_Hopper-v5_vanilla_seed1
  log_dir: benchmarks/bf16_hopper_epyc26/bf16_seed1
  log_every: 10
  eval_every: 10000
  eval_episodes: 5
  snapshot_frames: []
checkpoint:
  every: 10000
  keep: 1
  save_buffer: true
compile:
  compile: false
  compile_mode: null
  cudagraphs: false
resources:
  cpus: 4
  gpus: 0
  time_min: 2880
  mem_gb: 32
