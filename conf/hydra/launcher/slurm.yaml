# @package hydra.launcher
# Run a sweep on a SLURM cluster, unchanged:  vitlctl fly -m hydra/launcher=slurm ...
# Needs the cluster extra (pip install -e ".[cluster]": hydra-submitit-launcher).
# Partition, account and sizes are site settings: override them on the command line,
# e.g. hydra.launcher.partition=gpu hydra.launcher.timeout_min=30.
defaults:
  - submitit_slurm

timeout_min: 60
cpus_per_task: 2
mem_gb: 8
nodes: 1
tasks_per_node: 1
array_parallelism: 64
