# Two sweep jobs at a time on this machine (Hydra's joblib launcher; pip install -e '.[sweep]'):
#   python train.py -m hydra/launcher=local2 seed=0,1
# With threads=0 (the default) each job gets cores / n_jobs torch threads (here: 1 each on
# 2 cores), so the jobs do not thrash each other.
defaults:
  - joblib

n_jobs: 2                 # parallel jobs (processes)
