# Evaluate a trained M checkpoint on the test split: Table 1 (L1, DTW, Jerk, ARD) and more.
#   violin-evaluate ckpt=runs/m/latest.ckpt
defaults:
  - task: evaluate
  - data: synthetic
  - trainer: cpu
  - paths: default
  - hydra: default
  - experiment: null
  - optional task_experiment@_global_: ${task}/${experiment}
  - _self_

seed: 0
# windows: Table 1, every test window sampled alone (M's test_step). takes: the whole-take protocol, each test take
# generated long-form as violin-generate makes it and read by the oracle (violin_lightning/whole_takes.py); ckpt is
# then one M checkpoint, and takes sets the rows and the long-form joins.
protocol: windows
# table1: Table 1 (and its per-group and per-seed tables). field: also <out>_field, the measures music-to-motion
# papers report (FID_k, FID_g, Div, Beat Align, PFC, foot skating, the violin papers' measures, sample
# diversity; docs/measures.md), over the same rows.
measures: table1
takes:
  guides: [t, tracker, none, midi]   # one row per guide source (t: read by T; none: the paper's unguided M)
  mode: autoregressive               # or inpaint
  blend: null                        # null: conf/generate.yaml's
  overlap: null
  inpaint_join: null
# M checkpoint(s) to evaluate: a path, or a mapping {row name: path, or {ckpt: path, guide: {source, mode,
# rows}}} (a guided row; ckpt: mean with guide mode snap is the mean pose snapped onto the guide).
ckpt: ${paths.runs_dir}/m/latest.ckpt
# T, the transcriber of guided rows whose guide source is t.
t_ckpt: ${paths.runs_dir}/t/latest.ckpt
# take: a guided window follows its slice of the guide planned on its whole take's transcription (as
# long-form generation does); window: each window is transcribed and planned alone.
guide_context: take
# M's joints as predicted (raw), with rigid bones (rigid), or rigid with the feet planted (planted); a
# row of ckpt may set its own skeleton.
skeleton: raw
# A smoothing post-filter (beyond the paper): a Gaussian of this many frames along time, before the skeleton
# pass, the guide's rows kept (models/smoothing.py); 0 = off, the raw samples. A row of ckpt may set its own smooth.
smooth: 0.0
# The A that scores ARD; null = the A stored in M's checkpoint. judge_a: a second A (another seed).
a_ckpt: null
judge_a_ckpt: null
# The sampler (sampler, steps, eta) is set in task/evaluate.yaml, so that an experiment's
# task_experiment/evaluate/<experiment>.yaml may change it (experiment=paper: DDPM over all 1,000 steps).
seeds: [0]
# The split scored: test (the table), or val (choosing settings without looking at the test pieces).
split: test
# Number of windows (null = all).
n_windows: null
device: auto
out: ${paths.output_dir}/table
