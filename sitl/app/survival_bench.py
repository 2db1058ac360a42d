"""The survival targets of docs/survival.md, measured: ``python -m sitl.app.survival_bench WHAT``.

    capacity [--robots N] [--duration S] [--starts K] [--jitter-m J] [--laws L]
                                           E_true after S s, NBR_CAPACITY 64 vs >= N; with
                                           K > 1, over K starts (each robot moved by up to
                                           +-J m, seeded; the first unmoved): mean and spread
    ge [--duration S]                      9R3I at --ge 0.1,0.1,1,0: mean E_true last half / E(0)
    death [--duration S] [--laws L]        9R3I --fault death:5@5: recover_s per law, when the
                                           neighbours presumed robot 5 dead, when E_true first
                                           entered the band, and the fault-free run's recover_s
                                           from 5 s (the same metric without the fault)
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

from ..sim.faults import parse_spec, recover_s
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


def capacity(n: int, duration: float, starts: int = 1, jitter_m: float = 1e-6, laws: tuple[str, ...] = LAWS) -> None:
    """E_true after ``duration`` with NBR_CAPACITY 64 and with room for everyone. With
    ``starts`` > 1 the comparison is repeated from starts ``jitter_m`` apart (start 0 is the
    crowd itself), and a summary per law gives each capacity's mean and standard deviation
    and the largest relative difference between two starts of the same capacity: a law
    whose E_true at ``duration`` moves that much between starts a micrometre apart cannot
    be compared run against run."""
    base = crowd(n)
    big = max(n, 100)
    for law in laws:
        ends: dict[int, list[float]] = {64: [], big: []}
        for k in range(starts):
            d = dict(base)
            if k:
                rng = np.random.default_rng(k)
                d["robots"] = (np.array(base["robots"]) + rng.uniform(-jitter_m, jitter_m, (n, 2))).tolist()
            sc = parse(d)
            for cap in (64, big):
                t = time.perf_counter()
                r = Simulation(sc, RunOptions(controller=law, duration_s=duration, params={"NBR_CAPACITY": cap})).run()
                nodes = r.nodes
                ends[cap].append(float(r.E_true[-1]))
                print(json.dumps({"robots": n, "NBR_CAPACITY": cap, "controller": law, "duration_s": duration,
                                  "start": k, "jitter_m": jitter_m if k else 0.0, "E0": r.E0,
                                  "E_true_end": float(r.E_true[-1]), "E_reported_end": float(r.E_reported[-1]),
                                  "evicted": int(sum(nd.rx_counts[7] for nd in nodes)),
                                  "wall_s": round(time.perf_counter() - t, 1)}), flush=True)  # fmt: skip
        if starts > 1:
            m64, mbig = float(np.mean(ends[64])), float(np.mean(ends[big]))
            spread = max((max(v) - min(v)) / float(np.mean(v)) for v in ends.values())
            print(json.dumps({"summary": law, "robots": n, "starts": starts, "jitter_m": jitter_m,
                              "mean_64": m64, "sd_64": float(np.std(ends[64], ddof=1)),
                              f"mean_{big}": mbig, f"sd_{big}": float(np.std(ends[big], ddof=1)),
                              "mean_diff_rel": m64 / mbig - 1.0,
                              "single_run_diff_rel": ends[64][0] / ends[big][0] - 1.0,
                              "largest_diff_between_starts_rel": spread}), flush=True)  # fmt: skip


def ge(duration: float) -> None:
    sc = load("9r3i")
    for law in LAWS:
        r = Simulation(sc, RunOptions(controller=law, duration_s=duration, links=dict(GE_50))).run()
        half = len(r.E_true) // 2
        dead = int(sum(nd.rx_counts[8] for nd in r.nodes))
        print(json.dumps({"controller": law, "duration_s": duration, "E0": r.E0,
                          "E_mean_last_half_over_E0": float(np.mean(r.E_true[half:])) / r.E0,
                          "loss": r.link["all"]["loss"], "presumed_dead": dead}), flush=True)  # fmt: skip


def death(duration: float, laws: tuple[str, ...] = LAWS) -> None:
    """recover_s of ``death:5@5`` on 9R3I, and where the time goes: when every live robot had
    presumed robot 5 dead (the failure detector), when E_true first entered the band (the
    law), the last time it left it (the band's verdict), and the same metric from 5 s on
    the fault-free run (what the intruders alone do to it)."""
    sc = load("9r3i")
    f = parse_spec("death:5@5")
    for law in laws:
        sim = Simulation(sc, RunOptions(controller=law, duration_s=duration, faults=[f]))
        orig = sim.gcs.sample
        table: list[tuple[float, int]] = []  # (t, live robots that still use robot 5)

        def spy(t_s, z, intr, orig=orig, sim=sim):
            table.append((t_s, sum(int(nd.slot_of(5) >= 0 and nd.use[nd.slot_of(5)]) for nd in sim.nodes if nd.sysid != 5)))
            return orig(t_s, z, intr)

        sim.gcs.sample = spy
        r = sim.run()
        t, E = r.t_s, r.E_true
        ref = float(np.mean(E[t >= t[-1] - 1.0]))
        band = max(0.1 * abs(ref), 1e-3 * float(E[0]))
        inside = (t >= f.t_s) & (np.abs(E - ref) <= band)
        outside = (t >= f.t_s) & ~(np.abs(E - ref) <= band)
        clean = Simulation(sc, RunOptions(controller=law, duration_s=duration)).run()
        print(json.dumps({"controller": law, "fault": f.spec(), "faults": sim.faults.summary(t, E),
                          "presumed_dead_by_all_s": next((round(x - f.t_s, 3) for x, u in table if x >= f.t_s and u == 0), None),
                          "first_in_band_s": round(float(t[inside][0]) - f.t_s, 3) if inside.any() else None,
                          "last_out_of_band_at_s": round(float(t[outside][-1]), 3) if outside.any() else None,
                          "band": band, "E_ref": ref,
                          "fault_free_recover_s_from_5s": recover_s(clean.t_s, clean.E_true, f.t_s)}),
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
    ap.add_argument("--starts", type=int, default=1, help="capacity: starts per law (the first unmoved)")
    ap.add_argument("--jitter-m", type=float, default=1e-6, help="capacity: how far the other starts move each robot")
    ap.add_argument("--laws", default=",".join(LAWS), help="capacity, death: the laws (comma-separated)")
    a = ap.parse_args(argv)
    d = a.duration
    laws = tuple(a.laws.split(","))
    if a.what == "capacity":
        capacity(a.robots, d or 5.0, a.starts, a.jitter_m, laws)
    elif a.what == "ge":
        ge(d or 10.0)
    elif a.what == "death":
        death(d or 10.0, laws)
    elif a.what == "presumed":
        presumed(d or 60.0)
    elif a.what == "reader":
        reader()
    else:
        memory(d or 3600.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
