# Ablation: LEAST without the entropy-aware resizing (least.entropy_gamma = null).
# Paper Fig. ablation_1 (large maze, 10 seeds): the dynamic set size steadies LEAST.
#   wandb sweep sweeps/no_resizing.yaml   # prints the sweep id
#   wandb agent <entity>/<project>/<id>    # on each machine; one job at a time per agent
# Every job runs `python recipes/sac_least.py <key>=<value> ...` (Hydra overrides: ${args_no_hyphens}).
# The grid is the paper's; trim env.name or seed to fit a budget.
# "null" is a string: wandb writes least.entropy_gamma=null, Hydra's null (a YAML null would become
# "None").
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
  least.entropy_gamma:
    values: ["null", 0.05]
  logger.backend:
    value: wandb
  logger.mode:
    value: online                # a sweep agent talks to the wandb server anyway
  logger.group_name:
    value: ablation_no_resizing
  hydra.run.dir:                 # one run folder per job, even for agents started in the same second
    value: "outputs/sweeps/no_resizing/${now:%Y-%m-%d_%H-%M-%S-%f}"
