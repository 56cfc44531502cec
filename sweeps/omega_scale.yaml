# Ablation: the scale of the loss ratio ω (least.omega_scale).
# Paper §4.4.1, Fig. scale: ω in [0.3, 0.6] is robust; SAC is more sensitive to it than TD3.
#   wandb sweep sweeps/omega_scale.yaml   # prints the sweep id
#   wandb agent <entity>/<project>/<id>    # on each machine; one job at a time per agent
# Every job runs `python recipes/sac_least.py <key>=<value> ...` (Hydra overrides: ${args_no_hyphens}).
# The grid is the paper's; trim env.name or seed to fit a budget.
# TD3: program: recipes/td3_least.py.
program: recipes/sac_least.py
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
  least.omega_scale:
    values: [0.1, 0.3, 0.5, 0.7, 0.9]
  logger.backend:
    value: wandb
  logger.mode:
    value: online                # a sweep agent talks to the wandb server anyway
  logger.group_name:
    value: ablation_omega_scale
  hydra.run.dir:                 # one run folder per job, even for agents started in the same second
    value: "outputs/sweeps/omega_scale/${now:%Y-%m-%d_%H-%M-%S-%f}"
