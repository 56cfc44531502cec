# Ablation: γ of the entropy-aware reflection-set resizing (least.entropy_gamma).
# Paper Table table_3a: γ in [0, 0.1] is robust (TD3 on MuJoCo, DrQ-v2 on DMC).
#   wandb sweep sweeps/entropy_gamma.yaml   # prints the sweep id
#   wandb agent <entity>/<project>/<id>    # on each machine; one job at a time per agent
# Every job runs `python recipes/td3_least.py <key>=<value> ...` (Hydra overrides: ${args_no_hyphens}).
# The grid is the paper's; trim env.name or seed to fit a budget.
# DMC: program: recipes/drq_least.py with env.name values [walker-walk, quadruped-run, finger-turn_hard]
# (needs a GPU: device=cuda).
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
  least.entropy_gamma:
    values: [0.0, 0.05, 0.10, 0.15, 0.20]
  logger.backend:
    value: wandb
  logger.mode:
    value: online                # a sweep agent talks to the wandb server anyway
  logger.group_name:
    value: ablation_entropy_gamma
  hydra.run.dir:                 # one run folder per job, even for agents started in the same second
    value: "outputs/sweeps/entropy_gamma/${now:%Y-%m-%d_%H-%M-%S-%f}"
