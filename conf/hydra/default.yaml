# Run dirs: runs/<task>/<timestamp>; sweep jobs get a subdir named by their overrides, so they never collide.
run:
  dir: ${paths.runs_dir}/${task_name}/${now:%Y-%m-%d_%H-%M-%S}
sweep:
  dir: ${paths.runs_dir}/${task_name}/multirun/${now:%Y-%m-%d_%H-%M-%S}
  subdir: ${hydra.job.override_dirname}
job:
  chdir: false
  config:
    override_dirname:
      kv_sep: "="
      item_sep: ","
      exclude_keys: [experiment, paths.root_dir, paths.output_dir, paths.runs_dir, paths.data_dir, paths.cache_dir, ckpt_path, link_name]
