# Transcribe an audio file: the notes T hears (or the pitch tracker), tidied as the guide tidies them, as MIDI.
#   violin-transcribe audio=my.wav out=my.mid
defaults:
  - task: transcribe
  - paths: default
  - hydra: default
  - _self_

audio: ???
out: ${paths.output_dir}/transcription.mid  # written to a temporary sibling file, renamed when complete
overwrite: false      # replace an existing out file
# Who reads the notes: t (the transcriber T of t_ckpt, the guide's default) or tracker (pyin, no training).
source: t
t_ckpt: ${paths.runs_dir}/t/latest.ckpt
window: null          # T's frames per window; null: T's training window (from its checkpoint)
fps: 30               # source=tracker: pitch frames per second (T reads at the frame rate it was trained at)
device: auto
progress: true        # a progress bar over T's windows on long audio
