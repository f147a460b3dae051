# @package hydra.launcher
# The cluster launcher's code path (submitit) on this machine: each job is a
# submitit job run as a local process.  Use it to check a cluster sweep before
# sending it:  vitlctl fly -m hydra/launcher=cluster_local ...
defaults:
  - submitit_local

timeout_min: 60
cpus_per_task: 1
mem_gb: 4
