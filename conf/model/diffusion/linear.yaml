# @package model
# M's noise schedule (models/diffusion.py): T steps of the DDPM paper's linear beta schedule, from linear_start
# to linear_end. Composed into conf/model/m.yaml at the model's own level.
timesteps: 1000
schedule: linear
linear_start: 1.0e-4
linear_end: 0.02
