# Ablation: median vs mean as the reflection sets' centre (least.statistic).
# Paper Fig. q_line (Ant): the median gives a steadier threshold, without spikes.
#   wandb sweep sweeps/statistic.yaml   # prints the sweep id
#   wandb agent <entity>/<project>/<id>    # on each machine; one job at a time per agent
# Every job runs `python recipes/td3_least.py <key>=<value> ...` (Hydra overrides: ${args_no_hyphens}).
# The grid is the paper's; trim env.name or seed to fit a budget.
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
  least.statistic:
    values: [median, mean]
  logger.backend:
    value: wandb
  logger.mode:
    value: online                # a sweep agent talks to the wandb server anyway
  logger.group_name:
    value: ablation_statistic
  hydra.run.dir:                 # one run folder per job, even for agents started in the same second
    value: "outputs/sweeps/statistic/${now:%Y-%m-%d_%H-%M-%S-%f}"
