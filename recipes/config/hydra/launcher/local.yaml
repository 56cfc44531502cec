# Parallel local multirun (pip install -e ".[sweep]"): one worker process per job, n_jobs at a time.
#   python recipes/sac_least.py -m hydra/launcher=local seed=0,1,2 least.enabled=true,false
# Threads: joblib's loky backend sets OMP_NUM_THREADS = cpu_count // n_jobs in every worker (1 per
# job with n_jobs=2 on 2 cores), so the jobs do not fight over the cores; the state recipes' default
# num_threads=1 pins torch's pool as well (DrQ-v2's default, null, follows OMP_NUM_THREADS). Each job's run folder is its Hydra sweep sub-folder
# (multirun/<date>/<time>/<job number>), which logger.log_dir=null resolves to.
defaults:
  - joblib          # hydra-joblib-launcher's config; the keys below override it

n_jobs: 2           # jobs run at the same time (one worker process each)
