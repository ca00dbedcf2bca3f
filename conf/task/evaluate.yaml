# @package _global_
task_name: evaluate
# How M samples the evaluated windows: ddim (steps network evaluations, eta 0 = deterministic), the fast
# option, or ddpm (ancestral sampling over M's timesteps respaced to steps of them, one network evaluation
# each; steps = M's model.timesteps, 1000, is the full chain; eta is unused). experiment=paper evaluates
# with DDPM-1000 (task_experiment/evaluate/paper.yaml); docs/natural_motion.md measures the gap.
sampler: ddim
steps: 50
eta: 0.0
