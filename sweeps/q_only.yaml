# Ablation: the Q-only stop rule τ = ε (Eq. 1) vs the TD-weighted one τ = ω ε (Eq. 2): least.use_td_weight.
# Paper Fig. ablation_1 (large maze, 10 seeds): the dual criterion beats the Q-only one.
#   wandb sweep sweeps/q_only.yaml   # prints the sweep id
#   wandb agent <entity>/<project>/<id>    # on each machine; one job at a time per agent
# Every job runs `python recipes/sac_least.py <key>=<value> ...` (Hydra overrides: ${args_no_hyphens}).
# The grid is the paper's; trim env.name or seed to fit a budget.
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
  least.use_td_weight:
    values: [true, false]
  logger.backend:
    value: wandb
  logger.mode:
    value: online                # a sweep agent talks to the wandb server anyway
  logger.group_name:
    value: ablation_q_only
  hydra.run.dir:                 # one run folder per job, even for agents started in the same second
    value: "outputs/sweeps/q_only/${now:%Y-%m-%d_%H-%M-%S-%f}"
