"""What a simulated autopilot costs per robot and tick in lockstep.

``python -m sitl.app.autopilot_bench [SCENARIO] [--duration S] [--profile px4|ardupilot]`` runs the
scenario twice in one process, with ideal vehicles and with every robot on a simulated
autopilot (airborne, EKF offset 0), and prints one JSON object: the autopilot's own time per
robot-tick (its ``receive`` and ``step``, timed around each call), and the whole run's time
per robot-tick for both (the difference also holds the firmware's own vehicle-link work:
its flight manager, setpoint task and parsing the autopilot's telemetry). Times are CPU
time of this process (``time.process_time``), so a busy machine inflates them less than
wall-clock time would; the wall-clock times are given too.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from ..sim.lockstep import Simulation
from ..sim.world import RunOptions
from ..sim.scenario import load
from ..sim.trajectories import ScenarioError


def _timed(sim: Simulation) -> list[float]:
    """Wrap every autopilot's receive and step with a timer; returns [seconds, steps]."""
    acc = [0.0, 0.0]
    clock = time.process_time
    for ap in sim.aps:
        if ap is None:
            continue
        recv, step = ap.receive, ap.step

        def r(t_us, data, recv=recv):
            t0 = clock()
            recv(t_us, data)
            acc[0] += clock() - t0

        def s(t_us, dt, dist, step=step):
            t0 = clock()
            step(t_us, dt, dist)
            acc[0] += clock() - t0
            acc[1] += 1

        ap.receive, ap.step = r, s
    return acc


def measure(spec: str = "9r3i", duration_s: float = 20.0, profile: str = "px4") -> dict:
    """Run ``spec`` ideal and with ``profile`` autopilots; the figures :func:`main` prints."""
    sc = load(spec)
    n = len(sc.robots)
    opt = RunOptions(duration_s=duration_s)
    ideal = Simulation(sc, opt)
    c0, w0 = time.process_time(), time.perf_counter()
    r_ideal = ideal.run()
    cpu_ideal, wall_ideal = time.process_time() - c0, time.perf_counter() - w0
    sc.autopilots = [profile] * n
    sc.start, sc.ekf_offset_m = "airborne", 0.0
    sim = Simulation(sc, opt)
    acc = _timed(sim)
    c0, w0 = time.process_time(), time.perf_counter()
    r_ap = sim.run()
    cpu_ap, wall_ap = time.process_time() - c0, time.perf_counter() - w0
    ticks = round(duration_s / sim.dt) * n
    return {
        "scenario": sc.name, "profile": profile, "robots": n, "duration_s": duration_s,
        "autopilot_cpu_us_per_robot_tick": acc[0] / max(acc[1], 1) * 1e6,
        "run_cpu_us_per_robot_tick": {"ideal": cpu_ideal / ticks * 1e6, profile: cpu_ap / ticks * 1e6},
        "run_wall_us_per_robot_tick": {"ideal": wall_ideal / ticks * 1e6, profile: wall_ap / ticks * 1e6},
        "run_cpu_ratio": cpu_ap / cpu_ideal,
        "E_end_over_E0": {"ideal": float(r_ideal.E_true[-1] / r_ideal.E0), profile: float(r_ap.E_true[-1] / r_ap.E0)},
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.app.autopilot_bench", description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="9r3i")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--profile", choices=("px4", "ardupilot"), default="px4")
    a = ap.parse_args(argv)
    if not a.duration > 0:
        print("error: --duration must be > 0", file=sys.stderr)
        return 2
    try:
        out = measure(a.scenario, a.duration, a.profile)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
