"""Every error, fault and warning type of the project (a leaf: it imports nothing of the package).

* Bad input (:class:`InputError` and its kinds): a file, an option or a checkpoint that a command cannot
  use. Every console script turns one into one line on stderr that names the file or option and what is
  wrong, and exit code 2, with nothing half-written.
* Faults (:class:`RunFault` and its kinds): a run stopped by something that is not bad input; the message
  says what is kept. :class:`Terminated` is SIGTERM.
* Warnings: a file that loads, or an import that went through, but was repaired or deserves a look.
"""

from __future__ import annotations

import os
from pathlib import Path


class InputError(ValueError):
    """Bad input from the user (a file, an option, a checkpoint); the message names it."""


class CheckpointError(InputError):
    """A checkpoint that cannot be used: missing, unreadable, refused by the safe loader, or of the
    wrong kind; the message names the file."""


class RunFault(RuntimeError):
    """A run stopped by a fault that is not bad input; the message says what is kept."""


class NonFiniteLossError(RunFault):
    """A training step's loss was NaN or infinite."""


class CheckpointWriteError(RunFault):
    """A checkpoint could not be written (a full disk, a folder that vanished)."""


class Terminated(BaseException):  # noqa: N818 - like KeyboardInterrupt, not an error of the program
    """SIGTERM arrived. A ``BaseException``, so that ``except Exception`` handlers do not swallow it."""


class ScoreError(ValueError):
    """A score (or the file it came from) cannot be played on a violin or cannot be read."""


class ScoreWarning(UserWarning):
    """A score was changed to make it playable (transposed, trimmed, note dropped)."""


class TakeWarning(UserWarning):
    """A take that loads but was repaired (e.g. rotations re-orthonormalised); names the file."""


class _NamesFile:
    """An error about one file: ``path`` and ``problem`` kept, the message ``"<path>: <problem>"``."""

    def __init__(self, path: os.PathLike | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class TakeError(_NamesFile, ValueError):
    """A take that cannot be used. The message names the file and what is wrong."""


class PrepareError(RuntimeError):
    """A take that could not be prepared, or a cache that cannot be used; names the take/file."""


class RecordingError(_NamesFile, InputError):
    """A recording (markers, map, audio, MIDI, BVH) that cannot be imported (the project's
    :class:`~violin_lightning.errors.InputError`: one line, exit 2).

    The message names the file, the label or option concerned, and what is wrong:
    ``"<file>: <problem>"``. Nothing is written when it is raised.
    """


class RecordingWarning(UserWarning):
    """An import that went through but deserves a look (a low-confidence alignment, many gaps)."""


class LayoutMismatchError(ValueError):
    """A's layout (joints, rows, pitch range, fps) does not match the data or model it meets."""


class RotationError(ValueError):
    """A rotation that cannot be accepted (too far from orthonormal, or a reflection)."""
