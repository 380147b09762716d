# Sweeps on a Slurm cluster: hydra-submitit-launcher's submitit_slurm with tiebreak's sizes.
# tiebreak run -m hydra/launcher=slurm hydra.launcher.partition=cpu demos.seed=0,1,2 risk.percentile=1,5,10
# Jobs share the artifact store: artifacts.root must be on a filesystem every node sees
# (docs/reference.md, "Sweeps on a cluster").
defaults:
  - submitit_slurm

partition: null        # your cluster's partition (hydra.launcher.partition=...)
timeout_min: 60        # per job, minutes
cpus_per_task: 2       # the tabular pipeline uses up to 2 cores
mem_gb: 8
tasks_per_node: 1
nodes: 1
array_parallelism: 64  # jobs running at once
