# Ablation: the noise schedule's upper bound σ̄ (noise.sigma_max).
# Paper Table table.1a: best in [0.25, 0.35] for TD3 and [0.15, 0.25] for SAC.
#   wandb sweep sweeps/sigma_max.yaml   # prints the sweep id
#   wandb agent <entity>/<project>/<id>    # on each machine; one job at a time per agent
# Every job runs `python recipes/td3_least.py <key>=<value> ...` (Hydra overrides: ${args_no_hyphens}).
# The grid is the paper's; trim env.name or seed to fit a budget.
# SAC: program: recipes/sac_least.py (the same values).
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
  noise.sigma_max:
    values: [0.15, 0.25, 0.35, 0.45]
  logger.backend:
    value: wandb
  logger.mode:
    value: online                # a sweep agent talks to the wandb server anyway
  logger.group_name:
    value: ablation_sigma_max
  hydra.run.dir:                 # one run folder per job, even for agents started in the same second
    value: "outputs/sweeps/sigma_max/${now:%Y-%m-%d_%H-%M-%S-%f}"
