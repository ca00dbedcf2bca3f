# @package _global_
# The paper's evaluation: DDPM over all of M's 1,000 timesteps (the paper denoises with every step).
# DDIM stays the fast option (sampler=ddim steps=50); docs/natural_motion.md measures the gap.
sampler: ddpm
steps: 1000         # every timestep of M (T = model.timesteps): the full chain (fewer would respace it)
