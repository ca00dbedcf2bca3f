# SLURM through submitit: `violin-train-m -m ... hydra/launcher=submitit_slurm`, `make ablate ARGS="hydra/launcher=submitit_slurm"`.
# Needs the cluster extra (pip install "violin-lightning[cluster]"). One job per sweep point (one per λ arm).
# The launcher is hydra-submitit-launcher's, with the job's paths made absolute before submission and a
# requeued job resuming from its own last.ckpt (violin_lightning/launcher.py, hydra_plugins/violin_lightning_launcher/; docs/cluster.md).
_target_: hydra_plugins.violin_lightning_launcher.submitit.SlurmLauncher
# The SLURM partition (null: the cluster's default).
partition: null
# GPUs on each node, and one task (one DDP rank) per GPU: Lightning starts no processes of its own
# under SLURM. Match them with trainer=ddp trainer.devices=<gpus_per_node> trainer.num_nodes=<nodes>.
gpus_per_node: 1
tasks_per_node: ${.gpus_per_node}
# Nodes per job.
nodes: 1
# The job's time limit, minutes (the paper's 400k steps at batch 260 do not fit one day on one GPU:
# the job is requeued and resumes).
timeout_min: 1440
# Requeue on pre-emption and on the time limit: submitit requeues a pre-empted job every time and a
# timed-out job up to max_num_timeout times; either resumes from the job's checkpoints/last.ckpt.
max_num_timeout: 20
# SIGUSR2 this many seconds before the time limit: the job checkpoints and is requeued.
signal_delay_s: 120
cpus_per_task: 8
mem_gb: null
qos: null
account: null
constraint: null
comment: null
exclude: null
gres: null
cpus_per_gpu: null
gpus_per_task: null
mem_per_gpu: null
mem_per_cpu: null
# Extra sbatch options, e.g. {mail-user: me@example.org, mail-type: END}.
additional_parameters: {}
# Jobs of one sweep that may run at once.
array_parallelism: 256
# Shell lines run before srun in the sbatch script (e.g. [module load cuda, source .venv/bin/activate]).
setup: null
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
name: ${hydra.job.name}
stderr_to_stdout: false
