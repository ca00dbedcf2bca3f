"""What our Hydra launchers add to hydra-submitit-launcher's, which send a multirun to SLURM (or to local
processes) through submitit.

``hydra/launcher=submitit_slurm`` and ``hydra/launcher=submitit_local`` (``conf/hydra/launcher/``) name
``hydra_plugins.violin_lightning_launcher.submitit.SlurmLauncher`` and ``LocalLauncher`` (Hydra takes
launchers from the ``hydra_plugins`` package only): hydra-submitit-launcher's own with :class:`Stable`
mixed in (``pip install "violin-lightning[cluster]"``). It adds two things:

* **Stable paths.** A job never finds its inputs through the launching process's working directory:
  before the jobs are submitted, ``paths.root_dir`` and every relative path override
  (``paths.*``, ``ckpt_path``, ``model.a_checkpoint``, ``ckpt``, ``out``) are made absolute
  against the directory ``make`` was run in. Data, ``phase1-end.ckpt`` and A then resolve to the
  same files on any node of a shared file system.
* **Requeue that resumes.** When SLURM pre-empts a job or its time runs out, submitit calls
  :meth:`checkpoint` and requeues it (up to ``max_num_timeout`` times for the time limit). The
  requeued job resumes from its own ``checkpoints/last.ckpt`` (the pre-emption callback writes it on
  SIGTERM, and ``model_checkpoint`` every N steps) instead of starting again from ``ckpt_path``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: Overrides whose value is a path: made absolute before a job is submitted.
PATH_KEYS = ("paths.", "ckpt_path", "model.a_checkpoint", "ckpt", "out", "t_ckpt", "a_ckpt", "judge_a_ckpt")


def _is_path_key(key: str) -> bool:
    key = key.lstrip("+~")
    return any(key == k or (k.endswith(".") and key.startswith(k)) for k in PATH_KEYS)


def pin_paths(overrides: Sequence[str], cwd: str | Path | None = None) -> list[str]:
    """``overrides`` with every relative path value made absolute against ``cwd`` (default: the
    current directory), and ``paths.root_dir`` added (absolute) when it is not given. Values that
    are not paths (``null``, interpolations, sweeps, ``mean``) are kept."""
    base = Path(cwd or os.getcwd()).resolve()
    out, has_root = [], False
    for o in overrides:
        key, sep, val = o.partition("=")
        if sep and _is_path_key(key):
            has_root |= key.lstrip("+~") == "paths.root_dir"
            if val and val not in ("null", "mean") and not val.startswith(("/", "$", "{", "[")) and "," not in val:
                o = f"{key}={base / val}"
        out.append(o)
    if not has_root:
        out.append(f"paths.root_dir={base}")
    return out


def last_checkpoint(output_dir: str | Path) -> Path | None:
    """The job's own ``checkpoints/last.ckpt`` under ``output_dir``, if it has one."""
    last = Path(output_dir) / "checkpoints" / "last.ckpt"
    return last if last.exists() else None


def resume_overrides(overrides: Sequence[str], output_dir: str | Path) -> list[str]:
    """The overrides of a requeued job: ``ckpt_path`` replaced by the job's own ``last.ckpt`` when it
    has written one (else unchanged: it starts again as it first did)."""
    last = last_checkpoint(output_dir)
    if last is None:
        return list(overrides)
    return [o for o in overrides if not o.lstrip("+~").startswith("ckpt_path=")] + [f"ckpt_path={last.resolve()}"]


class Stable:
    """Mixed into hydra-submitit-launcher's launchers (see the module docstring)."""

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Any:
        return super().launch([pin_paths(o) for o in job_overrides], initial_job_idx)  # type: ignore[misc]

    def checkpoint(self, *args: Any, **kwargs: Any) -> Any:
        import submitit
        from hydra.core.hydra_config import HydraConfig

        if args and HydraConfig.initialized():
            args = (resume_overrides(args[0], HydraConfig.get().runtime.output_dir), *args[1:])
        return submitit.helpers.DelayedSubmission(self, *args, **kwargs)


def launcher_active(overrides: Sequence[str]) -> bool:
    """Whether ``overrides`` choose a launcher other than Hydra's basic one (then a single run goes
    through it as a one-job multirun, so that it runs where the sweep's jobs run)."""
    return any(o.split("=", 1)[0].lstrip("+~") == "hydra/launcher" and not o.endswith("=basic") for o in overrides)
