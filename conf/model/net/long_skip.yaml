# @package model
# M's network (models/motion/net.py): the long-skip transformer, 5 encoder and 4 decoder layers whose outputs are
# joined in reverse order. Composed into conf/model/m.yaml at the model's own level (model.d_model, ...).
d_model: 512
n_heads: 8
d_ff: 1024
n_enc: 5
n_dec: 4
dropout: 0.1
# The trunk's layer norm placement and positions (learned positions are bounded by max_len frames).
norm_first: true
positions: sinusoidal
max_len: 2048
