"""Where the Hydra configs live (a leaf: it imports nothing of the package).

:data:`CONFIG_PATH` is the repository's top-level ``conf/``: ``violin_lightning/conf`` links to it in a
checkout and is a copy of it inside the wheel. Every command composes its config from here.
"""

from __future__ import annotations

from pathlib import Path

#: The Hydra configs (``conf/``), as an absolute path for ``hydra.initialize_config_dir``.
CONFIG_PATH = str(Path(__file__).resolve().parent / "conf")
