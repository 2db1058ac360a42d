"""The task table's per-tick schedule: every task on the ticks its divider and phase name."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware.scheduler import Scheduler


@pytest.mark.parametrize("seed", range(20))
def test_schedule_lists_the_tasks_due_on_each_tick_in_table_order(seed: int) -> None:
    # Given a table of tasks with dividers of 100 Hz, phases (some out of range: never due),
    # a few turned off (div 0), and some run compiled
    rng = np.random.default_rng(seed)
    sched = Scheduler(7, 100)
    for j in range(int(rng.integers(1, 9))):
        div = int(rng.choice([0, 1, 2, 4, 5, 10, 20, 25, 50, 100]))
        phase = int(rng.integers(-1, div + 2)) if div else 0
        sched.add(f"t{j}", div, lambda t: None, phase)
    compiled = tuple(t.name for t in sched.tasks if rng.random() < 0.4)
    # When the table is scheduled
    sched.set_compiled(compiled)
    # Then each tick of the period lists exactly the tasks with tick % div == phase, in the
    # order they were added, and py_schedule the same without the compiled ones
    live = [t for t in sched.tasks if t.div > 0]
    period = math.lcm(*(t.div for t in live))
    assert len(sched.schedule) == len(sched.py_schedule) == period
    for k in range(period):
        due = [t for t in live if k % t.div == t.phase]
        assert sched.schedule[k] == due
        assert sched.py_schedule[k] == [t for t in due if t.name not in compiled]
