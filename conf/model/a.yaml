# A, the audio generator: hands + arms + bow (violin-local) -> frame-level MIDI.
_target_: violin_lightning.models.audio_generator.AudioGeneratorModule
d_model: 512
n_heads: 8
d_ff: 1024
n_enc: 5
n_dec: 4
dropout: 0.1
positions: sinusoidal
# Local attention: each frame attends to the frames within this many of it (null: the whole window).
attn_window: null
# How the local attention is computed, masked (a band mask) or banded (the band's keys only), and how
# dropout masks are drawn, torch or bytes (the rate quantised to 1/256): models/components/skip_transformer.py.
attention: masked
dropout_kind: torch
# Append each left fingertip's coordinates along and across every string (semitones, metres).
string_features: false
# Add gated kernels at the candidate pitches (each fingertip's stop on each string, the open strings)
# to the onset and frame logits; needs the left fingertips in the input rows.
pitch_candidates: false
candidate_sigma: 0.35
pitch_min: ${data.pitch_min}
pitch_max: ${data.pitch_max}
fps: ${data.fps}
lr: 1.0e-4
weight_decay: 0.01
warmup_steps: 1000
# torch.compile of the transformer trunk in place (state_dict keys unchanged; docs/cluster.md).
compile: false
norm_first: true
max_len: 2048
# The model-tensor rows A reads (null: the hands, arms, bow and violin rows, skeleton.A_INPUT_ROWS).
input_rows: null
# Append the normalised first differences of the input rows; output velocity sigmoid(v) * p_frame.
use_velocity_features: true
gate_velocity: true
# The roll losses: onset, frame and MIDI-velocity weights, and the positive weight of the rare onsets.
onset_weight: 1.0
frame_weight: 1.0
midi_velocity_weight: 1.0
onset_pos_weight: 5.0
# Thresholds that turn the onset and frame probabilities into notes (test/note_f1, the media).
onset_threshold: 0.5
frame_threshold: 0.5
# Training batches read at fit start for the velocity-feature RMS and the string-feature statistics.
feature_stats_batches: 16
# TensorBoard media (piano rolls and sonified notes) at validation, and their audio rate.
log_media: true
media_sample_rate: 16000
