# @package _global_
task_name: eval_transcription
