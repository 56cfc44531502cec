# SLURM multirun through submitit (pip install -e ".[sweep]"): one array task per job.
#   python recipes/sac_least.py -m hydra/launcher=slurm hydra.launcher.partition=<partition> seed=0,1,2,3,4 least.enabled=true,false
# The values below are placeholders for a 1M-frame state-based run; set the partition (and the
# account, if your cluster needs one) on the command line or in a copy of this file. DrQ-v2 needs
# a GPU: hydra.launcher.gpus_per_node=1 device=cuda.
defaults:
  - submitit_slurm  # hydra-submitit-launcher's config; the keys below override it

partition: null     # your cluster's partition (required by most clusters)
account: null       # the account to charge, where the cluster asks for one
timeout_min: 2880   # 48 h per job: a 1M-frame TD3 / SAC run on a few CPU cores, with margin
cpus_per_task: 4    # cores per job (the env steps on the CPU)
gpus_per_node: 0    # 1 for DrQ-v2 (device=cuda) or GPU training
tasks_per_node: 1   # one recipe process per job
nodes: 1
mem_gb: 32          # host memory per job (a 1M-transition replay buffer on the CPU fits in a few GB)
array_parallelism: 64  # array tasks running at once
max_num_timeout: 0  # no requeue: a requeued job would restart its run from frame 0; continue one with resume=<run folder>
setup:              # shell lines run before each job
  - export OMP_NUM_THREADS=${hydra.launcher.cpus_per_task}
  - export MUJOCO_GL=egl
