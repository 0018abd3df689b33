"""Comparing settings at equal time on a shared machine: interleaved runs on a process-CPU/2 clock.

Wall times of separate runs on a loaded machine move by tens of percent. The comparison scripts
(``scripts/defaults_sweep.py``, ``scripts/speed_accuracy.py --adaptive`` and its siblings) instead
render every setting of a scene in one process, interleaved -- the run whose clock is furthest
behind steps next -- so load from other work falls on all alike, and each run's clock is the
process's CPU time over 2 (the renderer's threads on the 2-core machine these ran on) spent in its
own steps: on a loaded machine a steadier estimate of a quiet machine's wall time than the wall
clock (which is kept too); it counts single-threaded host work at half its wall time.
"""
from __future__ import annotations

import resource
import time
from typing import Callable, Iterable


def cpu_seconds() -> float:
    """The process's user + system CPU seconds so far."""
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


class Clock:
    """A run's CPU/2 clock and wall clock, advanced only by what :meth:`time` runs."""

    def __init__(self, cpu_divisor: float = 2.0):
        self.divisor = cpu_divisor
        self.clock = 0.0            # process CPU seconds / divisor spent in timed calls
        self.wall = 0.0

    def time(self, fn: Callable, *args, **kw):
        c0, w0 = cpu_seconds(), time.perf_counter()
        out = fn(*args, **kw)
        c1, w1 = cpu_seconds(), time.perf_counter()
        self.clock += (c1 - c0) / self.divisor
        self.wall += w1 - w0
        return out


def interleave(runs: Iterable, done: Callable[[object], bool]) -> None:
    """Step (``run.step()``) the run with the smallest ``run.clock`` among those not ``done(run)``
    until every run is done: the runs progress together, so load from other work falls on all of
    them alike. ``done`` may read the other runs (e.g. "as far as the first run got")."""
    runs = list(runs)
    while True:
        behind = [r for r in runs if not done(r)]
        if not behind:
            return
        min(behind, key=lambda r: r.clock).step()


def interleaved(runs: dict, budget: float) -> None:
    """Step the run whose clock is furthest behind until every run has spent ``budget``."""
    interleave(runs.values(), lambda r: r.clock >= budget)
