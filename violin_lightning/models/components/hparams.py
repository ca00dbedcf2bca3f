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


def data_mismatches(hp, dm, keys) -> list[str]:
    """Each of ``keys`` where the data module ``dm`` has another value than the model's hyperparameters ``hp``
    (a key the data module does not have is not compared), as one phrase naming both values."""
    problems = []
    for key in keys:
        mine, theirs = hp[key], getattr(dm, key, None)
        if theirs is not None and abs(float(theirs) - float(mine)) > 1e-6:
            problems.append(f"{key} is {mine} in the model config but {theirs} in the data module")
    return problems
