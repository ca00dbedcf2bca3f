# M, the motion generator: an x0-predicting DDPM over violin-local motion.
_target_: violin_lightning.models.motion.module.MotionDiffusionModule
d_model: 512
n_heads: 8
d_ff: 1024
n_enc: 5
n_dec: 4
dropout: 0.1
n_performers: 6
n_prev: ${data.n_prev}
n_mels: ${data.n_mels}
fps: ${data.fps}
pitch_min: ${data.pitch_min}
pitch_max: ${data.pitch_max}
timesteps: 1000
schedule: cosine
lambda_ard: 0.0
# L_ARD's weight per sample: none, or alpha_bar (alpha_bar_t ** ard_gamma: x0_hat is blurry at high noise).
ard_weighting: none
ard_gamma: 1.0
# The loss terms beyond L_pose and λ_ARD·L_ARD, by name, each with its weight (0 = off, the paper's M;
# models/motion/losses.py): smoothness losses on x0's first and second differences (motion_velocity,
# acceleration), the bone-length loss (bone), the feet's velocity in the pelvis frame (foot), and the contact
# losses (contact, bow_contact; ELGAR's HICL and BICL) pulling the stopping fingertip onto its stop point and the
# bow hair onto the played string against each take's own guide. conf/levers/ composes them (levers=contact).
loss_weights:
  motion_velocity: 0.0
  acceleration: 0.0
  bone: 0.0
  foot: 0.0
  contact: 0.0
  bow_contact: 0.0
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
# The trunk's layer norm placement and positions (learned positions are bounded by max_len frames).
norm_first: true
positions: sinusoidal
max_len: 2048
# The linear schedule's endpoints (schedule: linear; the cosine schedule ignores them).
linear_start: 1.0e-4
linear_end: 0.02
# The sha256 of the A checkpoint M trains against: filled in when A is loaded, checked on a resume; null
# trains against whatever a_checkpoint holds.
a_sha256: null
adam_betas: [0.9, 0.999]
# The seed of the validation noise and of the test samples' per-window noise (violin-evaluate sets its own).
val_seed: 0
# Score sampled windows with the oracle's note measures and bowing F1.
oracle_measures: true
