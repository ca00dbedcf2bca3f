"""The one error type of the importer."""

from __future__ import annotations

import os
from pathlib import Path

from violin_lightning.errors import InputError


class RecordingError(InputError):
    """A recording (markers, map, audio, MIDI, BVH) that cannot be imported (the project's
    :class:`~violin_lightning.errors.InputError`: one line, exit 2).

    The message names the file, the label or option concerned, and what is wrong:
    ``"<file>: <problem>"``. Nothing is written when it is raised.
    """

    def __init__(self, path: os.PathLike | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class RecordingWarning(UserWarning):
    """An import that went through but deserves a look (a low-confidence alignment, many gaps)."""
