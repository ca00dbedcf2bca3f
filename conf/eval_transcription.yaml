# The robustness table of transcription (docs/transcription.md): whole test takes rendered in conditions T
# never trained on, read by T, the pitch tracker and basic-pitch, and played by the guided motion.
#   python -m violin_lightning.commands.eval_transcription experiment=demo [t_ckpt=...]   (make eval-transcription)
defaults:
  - task: eval_transcription
  - data: synthetic
  - paths: default
  - hydra: default
  - experiment: null
  - _self_

seed: 0
# T, the transcriber scored (and the guide of the motion).
t_ckpt: ${paths.runs_dir}/t/latest.ckpt
# M, the motion generator of the guided motion (motion: false scores the transcriptions only).
ckpt: ${paths.runs_dir}/m/latest.ckpt
motion: true
steps: 50             # DDIM steps of the guided motion
# Who reads the notes: t, tracker (pyin), basic-pitch (skipped with a notice when it is not importable).
sources: [t, tracker, basic-pitch]
split: test
takes: null           # the first N takes of the split (null: all)
conditions: null      # a subset of the rows, by name (null: all)
held_out_draws: 1     # rows of the randomiser at held-out seeds (one draw per take each)
# Applied to the renderings of base_soundfont (the first soundfont found when it is absent).
base_soundfont: FluidR3_GM
rooms: [0.5, 1.5, 2.5]            # RT60, s
room_distances: [close, distant]  # the microphone: the direct sound 12 dB over the reverberation, or 3 dB under
noise_kind: pink
noise_snr_db: [20, 10]
accompaniment_timbre: piano
accompaniment_snr_db: [6, 0]      # the violin against the accompaniment
# The tracker's and basic-pitch's notes by a hash of the audio (they do not depend on T); null: not kept.
cache: ${paths.cache_dir}/eval_transcription
device: auto
progress: true
out: ${paths.output_dir}/table
