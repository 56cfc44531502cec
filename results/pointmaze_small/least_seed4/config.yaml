least:
  enabled: true
  start_frames: 40000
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
  early_step: 20
seed: 4
device: cpu
num_threads: 1
preset: sota
resume: null
env:
  library: gymnasium
  name: pointmaze-small
  task: null
  max_episode_steps: 50
  maze_reward_type: l2
  maze_continuing_task: false
collector:
  total_frames: 200000
  init_random_frames: 2000
  frames_per_batch: 500
  num_envs: 1
  env_backend: serial
replay_buffer:
  size: 100000
  device: cpu
optim:
  utd_ratio: 1.0
  gamma: 0.95
  loss_function: l2
  fused_loss: auto
  fused_adam: true
  precision: fp32
  lr: 0.0003
  alpha_lr: 0.0003
  weight_decay: 0.0
  adam_eps: 1.0e-08
  batch_size: 256
  target_update_polyak: 0.995
  alpha_init: 1.0
network:
  hidden_sizes:
  - 256
  - 256
  activation: relu
  default_policy_scale: 1.0
  scale_lb: 0.1
  critic_dropout: 0.0
  critic_layer_norm: false
noise:
  sigma_min: 0.0
  sigma_max: 0.2
  temperature: 10.0
  offset: 5.0
logger:
  backend: csv
  mode: offline
  project_name: torchrl_least
  group_name: null
  exp_name: sac_pointmaze-small_least_seed4
  log_dir: results/pointmaze_small/least_seed4
  log_every: 2
  eval_every: 5000
  eval_episodes: 10
  snapshot_frames:
  - 200000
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
