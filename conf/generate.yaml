# Generate motion from an audio file with a trained M.
#   violin-generate audio=my.wav ckpt=runs/m/latest.ckpt
defaults:
  - task: generate
  - paths: default
  - hydra: default
  - _self_

audio: ???
ckpt: ${paths.runs_dir}/m/latest.ckpt
a_ckpt: null
out: ${paths.output_dir}
performer: 0
sampler: ddim
steps: 50
eta: 0.0
mode: autoregressive  # or: inpaint (overlapping windows constrained during sampling, cross-faded)
overlap: 0.5
seed: 0
device: auto
video: true
