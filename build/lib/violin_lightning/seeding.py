"""Counter-based seeds: a pure function of integers, so that what is drawn does not depend on order,
batch size, process or resume (training windows, per-window sampling noise)."""

from __future__ import annotations

from collections.abc import Iterable

import torch

_M64 = (1 << 64) - 1


def _mix64(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & _M64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _M64
    return x ^ (x >> 31)


def counter_hash(*values: int) -> int:
    """A 64-bit hash of a tuple of integers (splitmix64 chained); pure and platform independent."""
    h = 0x243F6A8885A308D3
    for v in values:
        h = _mix64(h ^ (int(v) & _M64))
    return h


#: Tag of the sampling-noise stream, so that it never coincides with another use of the same seed.
SAMPLING_STREAM = 0x5A3B1E


def window_generators(seed: int, windows: Iterable[int], device: str | torch.device = "cpu") -> list[torch.Generator]:
    """One ``torch.Generator`` per window, seeded by ``(seed, window index)``: a window's sampling noise
    is the same whatever batch it is drawn in and whatever comes before it."""
    out = []
    for w in windows:
        g = torch.Generator(device=device)
        g.manual_seed(counter_hash(SAMPLING_STREAM, int(seed), int(w)) % (1 << 63))
        out.append(g)
    return out
