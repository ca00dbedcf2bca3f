"""The project's error for bad input: a file, an option or a checkpoint that a command cannot use.

Every console script turns an :class:`InputError` into one line on stderr that names the file or
option and what is wrong, and exit code 2, with nothing half-written.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from the user (a file, an option, a checkpoint); the message names it."""


class CheckpointError(InputError):
    """A checkpoint that cannot be used: missing, unreadable, refused by the safe loader, or of the
    wrong kind; the message names the file."""
