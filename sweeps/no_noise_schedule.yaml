# Ablation: LEAST without its noise schedule (noise.offset = 1000: σ = σ* for every β).
# Paper Fig. ablation_1 (large maze, 10 seeds): the noise schedule steadies LEAST.
#   wandb sweep sweeps/no_noise_schedule.yaml   # prints the sweep id
#   wandb agent <entity>/<project>/<id>    # on each machine; one job at a time per agent
# Every job runs `python recipes/sac_least.py <key>=<value> ...` (Hydra overrides: ${args_no_hyphens}).
# The grid is the paper's; trim env.name or seed to fit a budget.
# σ̄ / (1 + exp(-10 β + 1000)) is 0 in float32, so σ = σ* (0 for SAC: no extra noise).
program: recipes/sac_least.py
method: grid
metric:
  name: eval/normalized_score
  goal: maximize
command:
  - ${env}
  - ${interpreter}
  - ${program}
  - ${args_no_hyphens}
parameters:
  seed:
    values: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
  env.name:
    values: [pointmaze-large]
  noise.offset:
    values: [5.0, 1000.0]
  logger.backend:
    value: wandb
  logger.mode:
    value: online                # a sweep agent talks to the wandb server anyway
  logger.group_name:
    value: ablation_no_noise_schedule
  hydra.run.dir:                 # one run folder per job, even for agents started in the same second
    value: "outputs/sweeps/no_noise_schedule/${now:%Y-%m-%d_%H-%M-%S-%f}"
