# Every sweep job as its own local process through submitit, with the job's paths made absolute and
# the requeue logic of submitit_slurm (violin_lightning/launcher.py): a dry run of the SLURM path on
# one machine. Needs the cluster extra (pip install "violin-lightning[cluster]").
_target_: hydra_plugins.violin_lightning_launcher.submitit.LocalLauncher
# GPUs visible to each job, and its time limit in minutes.
gpus_per_node: 0
tasks_per_node: 1
nodes: 1
timeout_min: 1440
cpus_per_task: null
mem_gb: null
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
name: ${hydra.job.name}
stderr_to_stdout: false
