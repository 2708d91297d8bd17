# SLURM through submitit: each job of a multirun becomes one SLURM job with one GPU (the paper's
# scale); the sweep's process waits for them and records their runs. Point MLFLOW_TRACKING_URI at
# a store every node reaches (a file on the shared filesystem, or an `mlflow server`):
#   python -m ia_bench -m hydra/launcher=slurm_gpu hydra.launcher.partition=gpu \
#       encoder=notl,noseg,all seed=1,2,3 scale=paper pretrain.device=cuda cache_dir=/shared/ia_bench_cache
defaults:
  - submitit_slurm
gpus_per_node: 1
tasks_per_node: 1
cpus_per_task: 10  # Ape-X actors and evaluation workers
mem_gb: 64
timeout_min: 4320
