# @package model
# M's noise schedule (models/diffusion.py): T steps of the cosine schedule of improved DDPM. Composed into
# conf/model/m.yaml at the model's own level; model/diffusion=linear picks the DDPM paper's linear schedule.
timesteps: 1000
schedule: cosine
# The linear schedule's endpoints: the cosine schedule ignores them.
linear_start: 1.0e-4
linear_end: 0.02
