"""``swarmcov bench``: what the control step costs and how fast the SITL runs.

* control step: one robot of 9R3I at its initial position, its neighbour table
  filled with the other eight, three intruder detections; the node's control
  task (Python call plus compiled kernel) timed call by call after warm-up;
  the median over ``steps`` calls, in microseconds; and the compiled step alone,
  in nanoseconds (both measured by ``sitl.timing``, which ``swarmcov paper`` uses too).
* SITL real-time factor: 9R3I end to end with all MAVLink traffic (every robot's
  broadcasts parsed by every other robot and by the ground station, tlog and
  CSV written), simulated seconds per wall-clock second.
* sweep throughput: a ``swarmcov sweep`` of 9R3I, 5 simulated seconds per run,
  over a 4-run grid (lloyd, loss 0 and 0.1, two seeds) with the default worker
  count, runs per wall-clock minute, worker start-up included.

Timings are wall-clock on a shared machine: compare numbers from one run.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from firmware.control import available_controllers

from .lockstep import RunOptions, Simulation
from .scenario import load
from .sweep import build_spec, run_sweep
from .timing import compiled_step_ns, control_step_us


def sitl_realtime_factor(scenario: str = "9r3i", duration_s: float = 10.0, controller: str = "lloyd") -> float:
    """Simulated seconds per wall second of a full run (kernels warmed up first)."""
    sc = load(scenario)
    Simulation(sc, RunOptions(controller=controller, duration_s=0.05)).run()  # warm-up
    with tempfile.TemporaryDirectory() as tmp:
        sim = Simulation(sc, RunOptions(controller=controller, duration_s=duration_s, out_dir=Path(tmp)))
        return sim.run().realtime_factor


def sweep_runs_per_min(scenario: str = "9r3i", run_s: float = 5.0, workers: int | None = None) -> tuple[float, int, int]:
    """Runs per minute of a small sweep (4 runs); returns (rate, runs, workers used)."""
    spec = build_spec(scenario, ["lloyd"], {"loss": [0.0, 0.1]}, seeds=2, duration_s=run_s)
    n = workers or os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = run_sweep(spec, Path(tmp), workers=n, progress=False, figures=False)
        wall = time.perf_counter() - t0
    return 60.0 * res.ran / wall, res.ran, min(n, res.ran)


def bench(steps: int = 5000, duration_s: float = 10.0) -> dict:
    ctl = {c: round(control_step_us(c, steps), 3) for c in available_controllers()}
    compiled = {c: round(compiled_step_ns(c), 1) for c in available_controllers()}
    rtf = round(sitl_realtime_factor("9r3i", duration_s), 2)
    rate, runs, workers = sweep_runs_per_min("9r3i", 5.0)
    ratio = {}
    if "rafc" in ctl and "scat" in ctl:
        ratio = {"rafc_scat_step": round(ctl["rafc"] / ctl["scat"], 3),
                 "rafc_scat_compiled": round(compiled["rafc"] / compiled["scat"], 3)}  # fmt: skip
    return {
        "control_step_us": ctl,
        "compiled_step_ns": compiled,
        "ratios": ratio,
        "sitl_realtime_factor": {"9r3i": rtf},
        "sweep_runs_per_min": round(rate, 1),
        "sweep_runs": runs,
        "sweep_run_s": 5.0,
        "sweep_workers": workers,
    }
