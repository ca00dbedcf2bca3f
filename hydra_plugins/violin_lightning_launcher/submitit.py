"""Hydra's launcher plugins of violin_lightning: hydra-submitit-launcher's SLURM and local launchers
with stable paths and requeue that resumes (:mod:`violin_lightning.launcher`). Hydra imports every
module of ``hydra_plugins`` when it starts, so this one stays light and works without the plugin.
"""

from __future__ import annotations

from typing import Any

from violin_lightning.launcher import Stable

try:
    from hydra_plugins.hydra_submitit_launcher import submitit_launcher
except ImportError:  # the cluster extra is not installed: the launchers say so when they are chosen
    submitit_launcher = None

if submitit_launcher is not None:

    class SlurmLauncher(Stable, submitit_launcher.SlurmLauncher):
        pass

    class LocalLauncher(Stable, submitit_launcher.LocalLauncher):
        pass

else:
    from hydra.plugins.launcher import Launcher

    class _Missing(Launcher):
        name = "submitit"

        def __init__(self, **_: Any) -> None:
            raise ImportError(
                f"hydra/launcher={self.name} needs hydra-submitit-launcher, which is not installed: "
                'pip install "violin-lightning[cluster]" (or hydra-submitit-launcher==1.2.0)'
            )

        def setup(self, **_: Any) -> None:  # pragma: no cover - never reached
            raise NotImplementedError

        def launch(self, *_: Any, **__: Any) -> Any:  # pragma: no cover - never reached
            raise NotImplementedError

    class SlurmLauncher(_Missing):  # type: ignore[no-redef]
        name = "submitit_slurm"

    class LocalLauncher(_Missing):  # type: ignore[no-redef]
        name = "submitit_local"
