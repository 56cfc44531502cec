# Ablation: the initial reflection-set size K (least.init_episodes), TD3 on Ant from 0.75M frames.
# Paper Table table_5: 250 episodes recommended (Ant 6836 ± 305).
#   wandb sweep sweeps/init_episodes.yaml   # prints the sweep id
#   wandb agent <entity>/<project>/<id>    # on each machine; one job at a time per agent
# Every job runs `python recipes/td3_least.py <key>=<value> ...` (Hydra overrides: ${args_no_hyphens}).
# The grid is the paper's; trim env.name or seed to fit a budget.
# least.max_episodes stays null: 2 K.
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
  least.init_episodes:
    values: [50, 150, 250, 350]
  least.start_frames:
    value: 750000
  logger.backend:
    value: wandb
  logger.mode:
    value: online                # a sweep agent talks to the wandb server anyway
  logger.group_name:
    value: ablation_init_episodes
  hydra.run.dir:                 # one run folder per job, even for agents started in the same second
    value: "outputs/sweeps/init_episodes/${now:%Y-%m-%d_%H-%M-%S-%f}"
