# T, the transcriber: log-mel -> MIDI rolls (onset, frame, velocity), A's output layout.
_target_: violin_lightning.models.transcriber.TranscriberModule
d_model: 256
n_heads: 4
d_ff: 512
n_enc: 4
n_dec: 3
dropout: 0.1
# Local attention: each frame attends to the frames within this many of it (null: the whole window).
attn_window: 4
# How the local attention is computed: masked (a band mask over the window) or banded (the band's keys only:
# the same function in linear time; models/components/skip_transformer.py).
attention: masked
# Dropout's masks: torch (nn.Dropout) or bytes (drawn as bytes, the rate quantised to 1/256: several times
# cheaper on CPU; models/components/dropout.py).
dropout_kind: torch
# Append the mel's frame-to-frame differences (note attacks).
mel_deltas: true
n_mels: ${data.n_mels}
fps: ${data.fps}
pitch_min: ${data.pitch_min}
pitch_max: ${data.pitch_max}
lr: 1.0e-3
weight_decay: 0.01
warmup_steps: 100
# The positive weight of the rare onsets in the onset loss.
onset_pos_weight: 5.0
# Thresholds that turn the onset and frame probabilities into notes.
onset_threshold: 0.5
frame_threshold: 0.5
# A run of sounding frames without an onset becomes a note when it lasts this many frames.
orphan_frames: 3
