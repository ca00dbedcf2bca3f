"""How the models compute, apart from what they compute: ``torch.compile`` of a trunk, and float32
sampling under a bf16 autocast.

* :func:`compile_trunk` compiles a submodule in place (``nn.Module.compile``): the module's
  ``state_dict`` keys stay as they are (no ``_orig_mod.`` prefix, which ``torch.compile(module)``
  would add), so a checkpoint written by a compiled model loads into an eager one and back.
* :func:`fp32_sampling` runs a sampler with autocast off. Under ``trainer=gpu`` (``bf16-mixed``)
  validation sampling would otherwise run its network in bf16 and return bf16-rounded motion, whose
  third difference (Jerk) amplifies the rounding. The weights of a mixed-precision model are
  float32, so with autocast off the whole chain is float32.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

import torch
from torch import nn

F = TypeVar("F", bound=Callable[..., Any])


def compile_trunk(module: nn.Module, enabled: bool, **options: Any) -> bool:
    """Compile ``module`` in place when ``enabled`` (once; ``options`` go to ``torch.compile``).
    Returns whether it is compiled."""
    if enabled and getattr(module, "_compiled_call_impl", None) is None:
        module.compile(**options)
    return getattr(module, "_compiled_call_impl", None) is not None


def fp32_sampling(fn: F) -> F:
    """Decorate a LightningModule's sampling method: it runs with autocast disabled on the module's
    device (and on the CPU), so its network evaluations and its result are float32 whatever autocast
    context the caller (Lightning's bf16-mixed validation, a user's ``torch.autocast``) opened."""

    @functools.wraps(fn)
    def wrapper(self: nn.Module, *args: Any, **kwargs: Any) -> Any:
        dev = next(self.parameters()).device.type
        with torch.autocast("cpu", enabled=False):
            if dev == "cpu":
                return fn(self, *args, **kwargs)
            with torch.autocast(dev, enabled=False):
                return fn(self, *args, **kwargs)

    return wrapper  # type: ignore[return-value]
