# Ablation: the bound of the stop threshold, least.clip: the band (default, docs/design.md §3: ω clipped to [0.25, 0.75]) vs the
# first version's column clip (τ clipped to the step's [min, max] of B_Q), which cut every episode within a few steps
# on this project's Hopper and maze runs (results/README.md).
#   wandb sweep sweeps/clip.yaml     # prints the sweep id
#   wandb agent <entity>/<project>/<id>    # on each machine; one job at a time per agent
# Every job runs `python recipes/sac_least.py <key>=<value> ...` (Hydra overrides: ${args_no_hyphens}).
# Not a paper figure: the grid is this project's own two tasks; trim env.name or seed to fit a budget.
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
    values: [pointmaze-medium, Hopper-v5]
  least.clip:
    values: [band, column]
  logger.backend:
    value: wandb
  logger.mode:
    value: online                # a sweep agent talks to the wandb server anyway
  logger.group_name:
    value: ablation_clip
  hydra.run.dir:                 # one run folder per job, even for agents started in the same second
    value: "outputs/sweeps/clip/${now:%Y-%m-%d_%H-%M-%S-%f}"
