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
