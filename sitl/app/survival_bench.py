"""The survival targets of docs/survival.md, measured: ``python -m sitl.app.survival_bench WHAT``.

    capacity [--robots N] [--duration S]   E_true after S s, NBR_CAPACITY 64 vs >= N
    ge [--duration S]                      9R3I at --ge 0.1,0.1,1,0: mean E_true last half / E(0)
    death [--duration S]                   9R3I --fault death:5@5: recover_s per law
    presumed [--duration S]                9R3I at 50 % bursty loss: live robots presumed dead
    memory [--duration S]                  RSS at the start and end of a long 9R3I run
    reader                                 FrameReader cost on hostile 64 KiB datagrams, µs per KiB

Each prints one JSON object per measurement.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import time

import numpy as np

from ..sim.faults import parse_spec
from ..sim.lockstep import Simulation
from ..sim.world import RunOptions
from ..sim.scenario import load, parse

LAWS = ("lloyd", "scat", "rafc")
GE_50 = {"ge": [0.1, 0.1, 1.0, 0.0]}  # p, r, 1-h, 1-k: 50 % average loss, bursts of ~10 frames


def crowd(n: int, seed: int = 7, side_m: float = 20.0) -> dict:
    """n robots at random in a side_m square with two intruders (the issue's set-up)."""
    rng = np.random.default_rng(seed)
    h = side_m / 2
    robots = rng.uniform(-h * 0.95, h * 0.95, (n, 2)).round(3).tolist()
    return {
        "name": f"crowd{n}", "duration_s": 5.0, "controller": "lloyd", "seed": seed, "robots": robots,
        "domain": {"vertices": [[-h, -h], [h, -h], [h, h], [-h, h]]},
        "intruders": [{"model": "circle", "start": [2.0, 0.0], "center": [0.0, 0.0], "period_s": 20.0},
                      {"model": "static", "start": [-4.0, 3.0]}],
    }  # fmt: skip


def _rss_mib() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def capacity(n: int, duration: float) -> None:
    sc = parse(crowd(n))
    for cap in (64, max(n, 100)):
        for law in LAWS:
            t = time.perf_counter()
            r = Simulation(sc, RunOptions(controller=law, duration_s=duration, params={"NBR_CAPACITY": cap})).run()
            nodes = r.nodes
            print(json.dumps({"robots": n, "NBR_CAPACITY": cap, "controller": law, "duration_s": duration,
                              "E0": r.E0, "E_true_end": float(r.E_true[-1]), "E_reported_end": float(r.E_reported[-1]),
                              "evicted": int(sum(nd.rx_counts[7] for nd in nodes)),
                              "wall_s": round(time.perf_counter() - t, 1)}), flush=True)  # fmt: skip


def ge(duration: float) -> None:
    sc = load("9r3i")
    for law in LAWS:
        r = Simulation(sc, RunOptions(controller=law, duration_s=duration, links=dict(GE_50))).run()
        half = len(r.E_true) // 2
        dead = int(sum(nd.rx_counts[8] for nd in r.nodes))
        print(json.dumps({"controller": law, "duration_s": duration, "E0": r.E0,
                          "E_mean_last_half_over_E0": float(np.mean(r.E_true[half:])) / r.E0,
                          "loss": r.link["all"]["loss"], "presumed_dead": dead}), flush=True)  # fmt: skip


def death(duration: float) -> None:
    sc = load("9r3i")
    f = parse_spec("death:5@5")
    for law in LAWS:
        sim = Simulation(sc, RunOptions(controller=law, duration_s=duration, faults=[f]))
        r = sim.run()
        print(json.dumps({"controller": law, "fault": f.spec(), "faults": sim.faults.summary(r.t_s, r.E_true)}),
              flush=True)  # fmt: skip


def presumed(duration: float) -> None:
    sc = load("9r3i")
    for law in LAWS:
        r = Simulation(sc, RunOptions(controller=law, duration_s=duration, links=dict(GE_50))).run()
        print(json.dumps({"controller": law, "duration_s": duration, "loss": r.link["all"]["loss"],
                          "presumed_dead": int(sum(nd.rx_counts[8] for nd in r.nodes))}), flush=True)  # fmt: skip


def memory(duration: float) -> None:
    sc = load("9r3i")
    sim = Simulation(sc, RunOptions(controller="rafc", duration_s=duration))
    marks: list[tuple[float, float]] = []
    next_mark = [0.0]

    def progress(frac: float) -> None:
        if frac >= next_mark[0]:
            marks.append((round(frac * duration), round(_rss_mib(), 1)))
            next_mark[0] += 0.1

    sim.run(progress)
    marks.append((duration, round(_rss_mib(), 1)))
    print(json.dumps({"duration_s": duration, "rss_mib": marks}), flush=True)


def reader() -> None:
    from protocol.codec import FrameReader

    rng = np.random.default_rng(0)
    cases = {
        "headers claiming 255-byte payloads every 10 bytes": (bytes.fromhex("fdff0000000000000000") * 6600)[:65536],
        "random bytes, 10 % STX": bytes(np.where(rng.random(65536) < 0.1, 0xFD,
                                                  rng.integers(0, 256, 65536)).astype(np.uint8)),
        "random bytes": rng.integers(0, 256, 65536, dtype=np.uint8).tobytes(),
    }  # fmt: skip
    for name, data in cases.items():
        for datagram in (True, False):
            best = math.inf
            for _ in range(5):
                r = FrameReader(wanted=(0,), datagram=datagram)
                t = time.perf_counter()
                r.feed(data)
                best = min(best, time.perf_counter() - t)
            print(json.dumps({"bytes": name, "reader": "datagram" if datagram else "stream",
                              "us_per_KiB": round(best * 1e6 / 64, 2)}), flush=True)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.app.survival_bench")
    ap.add_argument("what", choices=("capacity", "ge", "death", "presumed", "memory", "reader"))
    ap.add_argument("--robots", type=int, default=100)
    ap.add_argument("--duration", type=float)
    a = ap.parse_args(argv)
    d = a.duration
    if a.what == "capacity":
        capacity(a.robots, d or 5.0)
    elif a.what == "ge":
        ge(d or 10.0)
    elif a.what == "death":
        death(d or 10.0)
    elif a.what == "presumed":
        presumed(d or 60.0)
    elif a.what == "reader":
        reader()
    else:
        memory(d or 3600.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
