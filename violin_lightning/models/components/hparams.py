"""A LightningModule's hyperparameters as plain Python types, so that its checkpoints load with
``torch.load(weights_only=True)`` (a ``ListConfig`` or a NumPy scalar from a Hydra config would not).

Public API::

    plain_hparams(args, kinds) -> dict     # {name: kinds[name](value)} in the order of args
    optional(kind) -> converter             # None stays None, else kind(value)
    float_list(values) -> list[float]
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any

Converter = Callable[[Any], Any]


def optional(kind: Converter) -> Converter:
    """A converter that keeps None and applies ``kind`` to anything else."""

    def convert(value: Any) -> Any:
        return None if value is None else kind(value)

    return convert


def float_list(values: Iterable[Any]) -> list[float]:
    """``[float(v) for v in values]``."""
    return [float(v) for v in values]


def plain_hparams(args: Mapping[str, Any], kinds: Mapping[str, Converter]) -> dict[str, Any]:
    """``{name: kinds[name](value)}`` for every ``(name, value)`` of a constructor's ``args``, in their
    order. An argument without a converter is a ``KeyError`` naming it (a new argument must say its type)."""
    missing = [k for k in args if k not in kinds]
    if missing:
        raise KeyError(f"plain_hparams: no converter for {missing}")
    return {k: kinds[k](v) for k, v in args.items()}
