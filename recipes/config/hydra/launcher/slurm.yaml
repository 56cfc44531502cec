# SLURM multirun through submitit (pip install -e ".[sweep]"): one array task per job.
#   python recipes/td3_least.py -m hydra/launcher=slurm hydra.launcher.partition=<partition> seed=0,1,2,3,4 least.enabled=true,false
# Per-job CPUs, GPUs, time and memory come from the recipe's `resources` group (resources.cpus=8
# resources.time_min=600 on the command line); the partition (and the account, where the cluster
# needs one) from here or the command line. A job that times out or is preempted is requeued (up to
# max_num_timeout times) and continues from its run folder's latest checkpoint (resume=auto).
defaults:
  - submitit_slurm  # hydra-submitit-launcher's config; the keys below override it

partition: null     # your cluster's partition (required by most clusters)
account: null       # the account to charge, where the cluster asks for one
timeout_min: ${resources.time_min}
cpus_per_task: ${resources.cpus}
gpus_per_node: ${resources.gpus}
mem_gb: ${resources.mem_gb}
tasks_per_node: 1   # one recipe process per job
nodes: 1
array_parallelism: 64  # array tasks running at once
max_num_timeout: 3  # requeues after a timeout or preemption; each resumes from the job's latest checkpoint
setup:              # shell lines run before each job
  - export OMP_NUM_THREADS=${resources.cpus}
  - export MUJOCO_GL=egl
