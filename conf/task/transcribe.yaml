# @package _global_
task_name: transcribe
