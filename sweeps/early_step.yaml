# Ablation: the early-cut step e of the stop rate β (least.early_step).
# Paper Table table.2a (L = 1000, m = 50): [400, 500] is robust.
#   wandb sweep sweeps/early_step.yaml   # prints the sweep id
#   wandb agent <entity>/<project>/<id>    # on each machine; one job at a time per agent
# Every job runs `python recipes/td3_least.py <key>=<value> ...` (Hydra overrides: ${args_no_hyphens}).
# The grid is the paper's; trim env.name or seed to fit a budget.
# SAC: program: recipes/sac_least.py.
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
    values: [Walker2d-v5, HalfCheetah-v5, Ant-v5, Humanoid-v5]
  least.early_step:
    values: [300, 400, 500, 600]
  logger.backend:
    value: wandb
  logger.mode:
    value: online                # a sweep agent talks to the wandb server anyway
  logger.group_name:
    value: ablation_early_step
  hydra.run.dir:                 # one run folder per job, even for agents started in the same second
    value: "outputs/sweeps/early_step/${now:%Y-%m-%d_%H-%M-%S-%f}"
