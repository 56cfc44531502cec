# Ablation: when LEAST starts cutting (least.start_frames), TD3 on Ant with K = 250.
# Paper Table table_6: Ant 6836 ± 305 at a 0.75M start (1M frames).
#   wandb sweep sweeps/start_frames.yaml   # prints the sweep id
#   wandb agent <entity>/<project>/<id>    # on each machine; one job at a time per agent
# Every job runs `python recipes/td3_least.py <key>=<value> ...` (Hydra overrides: ${args_no_hyphens}).
# The grid is the paper's; trim env.name or seed to fit a budget.
# DMC (quadruped-run): program: recipes/drq_least.py.
program: recipes/td3_least.py
method: grid
metric:
  name: eval/episode_return
  goal: maximize
command:
  - ${env}
  - ${interpreter}
  - ${program}
  - ${args_no_hyphens}
parameters:
  seed:
    values: [0, 1, 2, 3, 4]
  env.name:
    values: [Ant-v5]
  least.start_frames:
    values: [250000, 500000, 750000, 1000000]
  least.init_episodes:
    value: 250
  logger.backend:
    value: wandb
  logger.mode:
    value: online                # a sweep agent talks to the wandb server anyway
  logger.group_name:
    value: ablation_start_frames
  hydra.run.dir:                 # one run folder per job, even for agents started in the same second
    value: "outputs/sweeps/start_frames/${now:%Y-%m-%d_%H-%M-%S-%f}"
