# Generate motion from an audio file with a trained M.
#   violin-generate audio=my.wav ckpt=runs/m/latest.ckpt
defaults:
  - task: generate
  - paths: default
  - hydra: default
  - _self_

audio: ???
ckpt: ${paths.runs_dir}/m/latest.ckpt
a_ckpt: null          # A for replay.wav; null: the A recorded in M's checkpoint
out: ${paths.output_dir}/generated  # written to a temporary sibling folder, renamed when complete
overwrite: false      # replace an existing, non-empty out folder
performer: 0
sampler: ddim         # or: ddpm (ancestral, M's timesteps respaced to steps; eta unused)
steps: 50             # network evaluations per window, 1..M's timesteps; ddpm: steps=1000 is the full chain
eta: 0.0
mode: autoregressive  # or: inpaint (overlapping windows constrained during sampling, cross-faded)
overlap: 0.25         # inpaint: fraction of the window shared with the previous one, in (0, 0.5]
batch_windows: 16     # inpaint: windows sampled jointly per round
inpaint_join: fuse    # inpaint: fuse (both windows' estimates cross-faded into one at every denoising step) or
                      # impose (each overlap replaced by the previous window's estimate, EDGE); docs/natural_motion.md
blend: 0.134          # autoregressive: the share of a window that starts before the previous one ends, cross-faded,
                      # in [0, 0.5]: 16 of the demo's 120 frames (docs/natural_motion.md, "Seams"); 0: windows abut
window: null          # frames per window; null: M's training window (from its checkpoint / run config)
seed: 0
device: auto
video: true           # preview.mp4 (needs ffmpeg; otherwise preview.png)
camera: side
# The files written beside motion.npz (always written), docs/animation.md: bvh (motion.bvh), c3d and trc
# (motion.c3d / motion.trc: the importer's marker set on the motion, with motion.wav, .mid and .json).
formats: [npz, bvh]
rig: null             # motion.bvh's skeleton: null (our 73 names, the playing rest posture), violin_lightning or
                      # mixamo (retargeting-ready: the preset's names, units and axes, a T-pose rest)
root: keep            # keep (the root as in motion.npz) or in_place (its travel over the floor taken off)
export_fps: null      # frame rate of motion.bvh, .c3d and .trc (e.g. 24, 30, 60, 120); null: M's
postfilter: false     # also store a seam-smoothed copy (x_local_smoothed) in motion.npz
# The guide the motion follows (guided generation, docs/guided.md): t (T transcribes the audio),
# tracker (pyin, no training), midi (the notes of guide_midi, a MIDI file aligned to the audio) or none
# (the paper's unguided M).
guide: t
guide_midi: null
t_ckpt: ${paths.runs_dir}/t/latest.ckpt
guide_mode: constrain  # constrain (while sampling) or snap (afterwards)
guide_rows: hands      # hands (both hands and the bow) or contact (the left fingertips and the bow)
skeleton: planted      # planted (one length per bone, feet still), rigid (bones only) or raw (M's joints as predicted)
smooth: 0.0            # post-filter: a Gaussian of this many frames along time before the skeleton pass, the guide's rows kept; 0 = off
