# A SLURM cluster through submitit (Hydra's submitit launcher; pip install -e '.[sweep]'):
#   python train.py -m hydra/launcher=slurm hydra.launcher.partition=cpu seed=0,1,2 modules=4,6
# Every job is one CPU task; with threads=0 (the default) it runs cpus_per_task torch threads.
# The values below fit the presets (6 modules: well under 2 h on 4 cores); edit for your site.
defaults:
  - submitit_slurm

timeout_min: 240          # wall-time limit per job (minutes)
cpus_per_task: 4          # CPU cores per job (= torch threads with threads=0)
mem_gb: 16                # memory per job (the 6-module buffer of 1e6 transitions: ~2 GB)
tasks_per_node: 1
nodes: 1
