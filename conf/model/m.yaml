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
# Beyond the paper (0 = off): smoothness losses on x0's first and second differences, and the bone-length
# loss (models.motion.losses.bone_loss) and the foot-velocity loss (foot_velocity_loss, in the pelvis frame).
motion_velocity_weight: 0.0
acceleration_weight: 0.0
bone_weight: 0.0
foot_weight: 0.0
# Beyond the paper (off by default; docs/guided.md): the guide as a second input stream, dropped for
# guide_dropout of the training windows (classifier-free) and shifted by up to guide_jitter frames; the
# contact losses (ELGAR's HICL and BICL) pulling the stopping fingertip onto its stop point and the bow
# hair onto the played string. Each take's training guide comes from its own MIDI (the prepared cache).
guide_conditioning: false
guide_dropout: 0.3
guide_jitter: 0.0
contact_weight: 0.0
bow_contact_weight: 0.0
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
