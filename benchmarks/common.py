"""What benchmarks share: timing under contention.

Torch's thread pool stalls badly when another process competes for the 2 cores, so every
measurement records the CPU share other processes used while it ran (system-wide busy time minus
this process's, over the wall time and the number of cores), and is repeated when that share is
high.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import psutil


@dataclass
class Timing:
    seconds: float
    other_cpu_share: float  # fraction of the machine's cores used by other processes
    tries: int


def _busy(t) -> float:
    return t.user + t.system + getattr(t, "nice", 0.0) + getattr(t, "irq", 0.0) + getattr(t, "softirq", 0.0)


class Window:
    """The other processes' CPU share over a window of time that is not one function call (e.g. the
    steps inside a ``Trainer.fit``): ``start()`` then ``stop() -> Timing``."""

    def __init__(self) -> None:
        self._me = psutil.Process(os.getpid())
        self._n = psutil.cpu_count() or 1
        self._t0 = None

    def start(self) -> None:
        self._sys0, self._me0, self._t0 = _busy(psutil.cpu_times()), self._me.cpu_times(), time.perf_counter()

    def stop(self) -> Timing:
        dt = time.perf_counter() - self._t0
        sys1, me1 = _busy(psutil.cpu_times()), self._me.cpu_times()
        mine = (me1.user - self._me0.user) + (me1.system - self._me0.system)
        return Timing(dt, max(0.0, (sys1 - self._sys0) - mine) / (dt * self._n), 1)


def measure(fn: Callable[[], object], max_other_share: float = 0.15, tries: int = 3) -> Timing:
    """Time ``fn()``; repeat (up to ``tries``) while other processes used more than ``max_other_share``
    of the cores; return the best run with the lowest contention."""
    me = psutil.Process(os.getpid())
    n = psutil.cpu_count() or 1
    best: Timing | None = None
    for i in range(1, tries + 1):
        sys0, me0, t0 = _busy(psutil.cpu_times()), me.cpu_times(), time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        sys1, me1 = _busy(psutil.cpu_times()), me.cpu_times()
        mine = (me1.user - me0.user) + (me1.system - me0.system)
        other = max(0.0, (sys1 - sys0) - mine) / (dt * n)
        cur = Timing(dt, other, i)
        if best is None or (cur.other_cpu_share <= max_other_share and cur.seconds < best.seconds) or (
            best.other_cpu_share > max_other_share and cur.other_cpu_share < best.other_cpu_share
        ):
            best = cur
        if cur.other_cpu_share <= max_other_share:
            break
    assert best is not None
    best.tries = i
    return best


def fmt_share(t: Timing) -> str:
    return f"{100 * t.other_cpu_share:.0f}% other CPU ({t.tries} tr{'y' if t.tries == 1 else 'ies'})"
