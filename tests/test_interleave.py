"""The equal-time comparisons' interleaving (ppm_cl.validation.interleave; scripts/defaults_sweep.py,
scripts/speed_accuracy.py --adaptive and the other switches)."""
from __future__ import annotations

import sys
from pathlib import Path

from ppm_cl.validation.interleave import Clock, interleave, interleaved

ROOT = Path(__file__).resolve().parents[1]


class Fake:
    """A run whose every step costs ``cost`` on its clock."""

    def __init__(self, name, cost, log):
        self.name, self.cost, self.log, self.clock, self.passes = name, cost, log, 0.0, 0

    def step(self):
        self.log.append(self.name)
        self.clock += self.cost
        self.passes += 1


def test_the_run_furthest_behind_steps_next():
    log = []
    runs = {"a": Fake("a", 1.0, log), "b": Fake("b", 2.0, log)}
    interleaved(runs, 4.0)
    # a is cheaper: it steps twice per step of b, and both stop once past the budget
    assert log == ["a", "b", "a", "a", "b", "a"], log
    assert runs["a"].clock == 4.0 and runs["b"].clock == 4.0


def test_compare_interleaved_ends_at_the_baselines_time_and_passes():
    """speed_accuracy's rule: the baseline to N passes, every other run to N passes and to the
    baseline's clock then (a slower run stops at N, past T; a faster one goes past N to T)."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from speed_accuracy import compare_interleaved
    for cost, passes_other in ((1.5, 10), (0.5, 20)):
        log = []
        base, other = Fake("off", 1.0, log), Fake("on", cost, log)
        T = compare_interleaved([base, other], 10)
        assert T == 10.0 and base.passes == 10
        assert other.passes == passes_other and other.clock >= T
        # interleaved: the slower run never falls a whole step behind while the baseline runs
        assert abs(log[:12].count("off") * 1.0 - log[:12].count("on") * cost) <= max(1.0, cost)


def test_clock_counts_only_what_it_times():
    c = Clock()
    c.time(sum, range(200_000))
    t = c.clock
    sum(range(2_000_000))                   # not timed
    assert c.clock == t and c.wall > 0 and c.clock >= 0
    assert interleave([], lambda r: True) is None
