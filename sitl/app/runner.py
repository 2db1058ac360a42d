"""Run a scenario and write everything a user reads afterwards.

``DIR/telemetry.tlog``, ``coverage.csv``, ``truth.csv`` and ``run.mcap`` (unless
``--no-mcap``) are written by the ground station while the run goes; ``summary.json``
and ``figures/`` at the end (``figures/run.gif`` with ``--animate``).
"""

from __future__ import annotations

import argparse
import json
import pathlib
from typing import Any

from ..sim.lockstep import Simulation
from ..sim.realtime import RealtimeOptions, RealtimeSwarm
from ..sim.scenario import Scenario
from ..sim.world import RunOptions, RunResult
from .link_flags import cli_overrides
from .metrics import metrics_of
from .viz_cli import fault_schedule, open_viz

SNAPSHOT_TIMES = (0.0, 0.2, 1.0, 3.0, 6.0, 10.0)


def options_from_args(a: argparse.Namespace, out_dir: pathlib.Path | None) -> RunOptions:
    return RunOptions(
        controller=a.controller, duration_s=a.duration, seed=a.seed, out_dir=out_dir,
        noise_m=a.noise, detect_noise_m=a.detect_noise, disturbance_mps=a.disturbance,
        params=dict(a.param), links=cli_overrides(a), signing=getattr(a, "signing_key", None),
        record_dir=getattr(a, "record", None), tlog_zero_time=getattr(a, "tlog_zero_time", False),
        faults=list(getattr(a, "fault", None) or []),
    )  # fmt: skip


def summary_of(sc: Scenario, sim: Simulation, res: RunResult) -> dict[str, Any]:
    return {
        "scenario": sc.name,
        "controller": res.controller,
        "seed": res.seed,
        "duration_s": res.duration_s,
        "robots": len(sc.robots),
        "intruders": len(sc.intruders),
        "domain": sc.domain.tolist(),
        "density": {"A": sc.density.amp, "sigma": sc.density.sigma, "base": sc.density.base},
        "noise_m": sim.noise_m,
        "detect_noise_m": sim.detect_noise_m,
        "disturbance_mps": sim.disturbance_mps,
        **metrics_of(res),
        "wall_s": res.wall_s,  # the loop's (kernel_load_s, before it, is not in it)
        "kernel_load_s": res.kernel_load_s,
        "tlog_epoch_us": sim.gcs.tlog_epoch_us,  # Unix time of t = 0 in telemetry.tlog (0: from zero)
        "realtime_factor": res.realtime_factor,
        "link_overrides": sim.link_overrides,
        "radio": {"partition_blocked": sim.net.blocked,
                  "tail_drops": sum(r.drops for r in {id(r): r for r in sim.net.radios.values()}.values())},
        "link": res.link,
        "signing": res.signing,
        "flight": res.flight,  # per robot: flight-manager states (None: ideal vehicles)
        "faults": [] if getattr(sim, "faults", None) is None else sim.faults.summary(res.t_s, res.E_true),
        "survival": survival_counters(res.nodes),
    }


def survival_counters(nodes) -> dict[str, int]:
    """The swarm's totals of the counters docs/survival.md describes."""
    from firmware import comms

    out = {"evicted": 0, "refused": 0, "presumed_dead": 0, "rejected": 0, "crc_bad": 0, "guard_resets": 0}
    for nd in nodes or []:
        rx = getattr(nd, "rx_counts", None)
        if rx is None or len(rx) < comms.RX_COUNTS:  # a robot in its own process: not visible here
            continue
        out["evicted"] += int(rx[comms.RX_EVICTED])
        out["refused"] += int(rx[comms.RX_DROPPED])
        out["presumed_dead"] += int(rx[comms.RX_PRESUMED_DEAD])
        out["rejected"] += int(rx[comms.RX_REJECTED]) + int(getattr(nd, "rejected_inputs", 0))
        out["crc_bad"] += int(rx[comms.RX_BAD])
        out["guard_resets"] += int(getattr(nd, "guard_resets", 0))
    return out


def reference_k(sc: Scenario, res: RunResult) -> float:
    """k of the reference bound E(0) e^(-kt) (eq. (19)): the law's own k (SCAT_K, RAFC_K);
    Lloyd has none, so its plot shows the scenario's RAFC_K, the paper's k."""
    from firmware.params import ParamTable

    nodes = getattr(res, "nodes", None)
    params = nodes[0].params if nodes else ParamTable(sc.params)
    return float(params.get("SCAT_K" if res.controller == "scat" else "RAFC_K"))


def write_figures(out: pathlib.Path, sc: Scenario, res: RunResult, k: float | None = None) -> list[pathlib.Path]:
    from groundstation import figures

    if k is None:
        k = reference_k(sc, res)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    snaps = [t for t in SNAPSHOT_TIMES if t <= res.duration_s + 1e-9]
    if snaps[-1] < res.duration_s - 1e-9:
        snaps.append(res.duration_s)
    title = f"{sc.name.upper()} {res.controller}"
    paths = [fig_dir / "snapshots.png", fig_dir / "coverage_error.png", fig_dir / "link_loss.png"]
    figures.plot_snapshots(paths[0], sc.domain, res.t_s, res.robot_xy, res.intruder_xy, snaps, title)
    series = {"E_true": (res.t_s, res.E_true), "E_reported": (res.t_s, res.E_reported)}
    marks = [(f.t_s, None if f.duration_s is None else f.end_s, f.spec()) for f in getattr(res, "faults", [])]
    figures.plot_error(paths[1], series, k, res.E0, f"{title}: coverage error", marks=marks)
    per = {s: (v["received"], v["lost"]) for s, v in res.link.items() if s != "all" and v["lost"] is not None}
    figures.plot_link_stats(paths[2], per)
    if res.flight:
        paths.append(figures.plot_flight_states(fig_dir / "flight_states.png", res.flight, res.duration_s,
                                                f"{title}: flight states"))  # fmt: skip
    return paths


def write_animation(out: pathlib.Path, sc: Scenario, res: RunResult, k: float | None = None) -> list[pathlib.Path]:
    """``figures/run.gif`` (and ``run.mp4`` when ffmpeg is on the PATH) of the run."""
    from groundstation.animation import animate_run

    if k is None:
        k = reference_k(sc, res)
    title = f"{sc.name.upper()} {res.controller}"
    return animate_run(out / "figures" / "run.gif", sc.domain, res.t_s, res.robot_xy, res.intruder_xy,
                       {"E_true": res.E_true, "E_reported": res.E_reported}, k, res.E0, title)


def run_and_write(sc: Scenario, out: pathlib.Path, a: argparse.Namespace, figures: bool = True) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    sim = Simulation(sc, options_from_args(a, out))
    sim.gcs.sink = open_viz(sc.domain, out, a, lockstep=True)
    if sim.gcs.sink is not None:  # faults the simulator applies, where it has them
        sim.gcs.sink.schedule_faults(fault_schedule(getattr(sim, "faults", None)))
    res = sim.run()
    summary = summary_of(sc, sim, res)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if figures:
        write_figures(out, sc, res)
    if getattr(a, "animate", False):
        write_animation(out, sc, res)
    return summary


def run_realtime(sc: Scenario, out: pathlib.Path, opt: RunOptions, rt: RealtimeOptions,
                 figures: bool = True, sink=None) -> dict:  # fmt: skip
    """Run in real time and write what ``swarmcov run`` writes (plus a ``realtime`` section).

    ``sink``: also handed what the ground station hears and samples (run.mcap, live)."""
    out.mkdir(parents=True, exist_ok=True)
    swarm = RealtimeSwarm(sc, opt, rt)
    swarm.world.gcs.sink = sink
    if sink is not None and swarm.faults is not None:  # faults the world applies, as in lockstep
        sink.schedule_faults(fault_schedule(swarm.faults))
    res = swarm.run(opt.duration_s)
    summary = summary_of(sc, swarm.world, res)
    summary["realtime"] = swarm.realtime_summary()
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if figures:
        write_figures(out, sc, res)
    return summary
