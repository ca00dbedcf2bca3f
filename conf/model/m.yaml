# M, the motion generator: an x0-predicting DDPM over violin-local motion. It composes three nodes, each a config
# group beside this file: net (conf/model/net/), diffusion (conf/model/diffusion/: cosine or linear) and loss
# (conf/model/loss/). Their files say `# @package model`, so every key keeps its name (model.d_model,
# model.schedule, model.lambda_ard, model.loss_weights.bone) and a node is swapped whole: model/diffusion=linear.
defaults:
  - net: long_skip
  - diffusion: cosine
  - loss: paper
  - _self_

_target_: violin_lightning.models.motion.module.MotionDiffusionModule
n_performers: 6
n_prev: ${data.n_prev}
n_mels: ${data.n_mels}
fps: ${data.fps}
pitch_min: ${data.pitch_min}
pitch_max: ${data.pitch_max}
# Beyond the paper (off by default; docs/guided.md): the guide as a second input stream, dropped for
# guide_dropout of the training windows (classifier-free) and shifted by up to guide_jitter frames. Each take's
# training guide comes from its own MIDI (the prepared cache).
guide_conditioning: false
guide_dropout: 0.3
guide_jitter: 0.0
a_checkpoint: ${paths.runs_dir}/a/latest.ckpt
compute_ard: true
# Each training step's timesteps and noise are seeded by (noise_seed, global_step), drawn for the whole global
# batch (each rank takes its rows): resumes are exact, and DDP draws what one process draws.
noise_seed: ${seed}
lr: 1.0e-4
weight_decay: 0.01
warmup_steps: 1000
val_sampler_steps: 50
val_sample_batches: 1
# torch.compile of the skip-transformer trunk in place (state_dict keys unchanged; docs/cluster.md).
compile: false
# The sha256 of the A checkpoint M trains against: filled in when A is loaded, checked on a resume; null
# trains against whatever a_checkpoint holds.
a_sha256: null
adam_betas: [0.9, 0.999]
# The seed of the validation noise and of the test samples' per-window noise (violin-evaluate sets its own).
val_seed: 0
# Score sampled windows with the oracle's note measures and bowing F1.
oracle_measures: true
