"""``swarmcov bench``: what the control step costs and how fast the SITL runs.

* control step: one robot of 9R3I at its initial position, its neighbour table
  filled with the other eight, three intruder detections; the node's control
  task (Python call plus compiled kernel) timed call by call after warm-up;
  the median over ``steps`` calls, in microseconds; and the compiled step alone,
  in nanoseconds (both measured by ``sitl.app.timing``, which ``swarmcov paper`` uses too);
  and the batched lockstep's compiled tick (every robot's control task and due hot streams in
  one call, over 100 ticks of 9R3I), µs per robot-tick.
* telemetry: each hot message (LOCAL_POSITION_NED, GLOBAL_POSITION_INT,
  COVERAGE_STATE, HEARTBEAT) sent by one robot's telemetry task, median µs, through
  pymavlink (``python``, the signed path) and through the compiled encoders
  (``compiled``, the unsigned path); and the compiled encoder alone, ns per frame
  inside compiled code.
* SITL real-time factor: 9R3I end to end with all MAVLink traffic (every robot's
  broadcasts parsed by every other robot and by the ground station, tlog and
  CSV written), simulated seconds per wall-clock second.
* scaling: the same full run for N = 9, 25, 100, 250 robots (9R3I, 25R4I, 100R2I,
  250R4I; shorter horizons for more robots), its real-time factor, wall µs per
  robot-tick, and the share of the wall time in each phase of the loop (firmware,
  network, ground station, the rest of the world), from timers around the phases.
* sweep throughput: a ``swarmcov sweep`` of 9R3I, 5 simulated seconds per run,
  over a 16-run grid (lloyd, loss 0 and 0.1, eight seeds) with the default worker
  count, runs per wall-clock minute, worker start-up included; and the same grid with
  32 seeds (64 runs), where the start-up weighs a quarter as much.

Timings are wall-clock on a shared machine: compare numbers from one run.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from firmware.control import available_controllers

from ..sim.lockstep import Simulation
from ..sim.world import RunOptions
from ..sim.scenario import load
from .sweep import build_spec, run_sweep
from .timing import (
    batched_tick_us,
    compiled_step_ns,
    control_step_us,
    encoder_ns,
    receive_us,
    telemetry_task_us,
)


def sitl_realtime_factor(scenario: str = "9r3i", duration_s: float = 10.0, controller: str = "lloyd") -> float:
    """Simulated seconds per wall second of a full run (kernels warmed up first)."""
    sc = load(scenario)
    Simulation(sc, RunOptions(controller=controller, duration_s=0.05)).run()  # warm-up
    with tempfile.TemporaryDirectory() as tmp:
        sim = Simulation(sc, RunOptions(controller=controller, duration_s=duration_s, out_dir=Path(tmp)))
        return sim.run().realtime_factor


#: The scaling table: (robots, built-in scenario, its horizon as a share of 9R3I's).
SCALING = ((9, "9r3i", 1.0), (25, "25r4i", 0.5), (100, "100r2i", 0.2), (250, "250r4i", 0.1))
PHASES = ("firmware", "network", "groundstation", "world")


def scaling_row(scenario: str, duration_s: float, controller: str = "lloyd") -> dict:
    """One row of the scaling table: a full lockstep run of ``scenario`` (all MAVLink traffic,
    tlog and CSVs written; kernels warmed up first), its real-time factor, wall µs per
    robot-tick and the share of the loop's wall time in each phase (``RunResult.phases_s``)."""
    sc = load(scenario)
    Simulation(sc, RunOptions(controller=controller, duration_s=0.05)).run()  # warm-up
    with tempfile.TemporaryDirectory() as tmp:
        sim = Simulation(sc, RunOptions(controller=controller, duration_s=duration_s, out_dir=Path(tmp)))
        res = sim.run()
    ticks = round(res.duration_s / sim.dt)
    total = sum(res.phases_s.values()) or 1.0
    return {
        "scenario": scenario,
        "robots": sim.n,
        "sim_s": round(res.duration_s, 3),
        "wall_s": round(res.wall_s, 6),
        "realtime_factor": round(res.realtime_factor, 2),
        "robot_tick_us": round(res.wall_s / (ticks * sim.n) * 1e6, 3),
        "share": {p: round(res.phases_s[p] / total, 3) for p in PHASES},
    }


def scaling(duration_s: float = 10.0) -> list[dict]:
    """The scaling table, one row per entry of :data:`SCALING` (9R3I for ``duration_s``)."""
    return [scaling_row(name, max(0.5, duration_s * frac)) for _, name, frac in SCALING]


def scaling_figure(rows: list[dict], path: Path) -> Path:
    """Real-time factor and µs per robot-tick against N (log axes), and the phase shares."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["robots"] for r in rows]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    a1.loglog(n, [r["realtime_factor"] for r in rows], "o-", label="real-time factor")
    a1.loglog(n, [r["robot_tick_us"] for r in rows], "s-", label="µs per robot-tick")
    a1.set_xlabel("robots N")
    a1.set_xticks(n, [str(v) for v in n])
    a1.grid(True, which="both", alpha=0.3)
    a1.legend()
    a1.set_title("lockstep, all MAVLink traffic (Lloyd)")
    bottom = [0.0] * len(rows)
    x = range(len(rows))
    for p in PHASES:
        v = [r["share"][p] for r in rows]
        a2.bar(x, v, bottom=bottom, label=p)
        bottom = [b + w for b, w in zip(bottom, v, strict=True)]
    a2.set_xticks(list(x), [f"{r['robots']}\n{r['scenario']}" for r in rows])
    a2.set_ylabel("share of wall time")
    a2.set_ylim(0, 1)
    a2.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    a2.set_title("where the time goes")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


TABLE_BEGIN = "<!-- scaling table: generated by swarmcov bench --markdown-from; do not edit -->"
TABLE_END = "<!-- end of scaling table -->"


def scaling_markdown(res: dict) -> str:
    """The scaling table of a ``swarmcov bench --json`` result, as Markdown."""
    lines = [
        "| robots | scenario | simulated s | × real time | µs per robot-tick | firmware | network "
        "| ground station | world |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in res["scaling"]:
        sh = r["share"]
        lines.append(
            f"| {r['robots']} | {r['scenario']} | {r['sim_s']:g} | {r['realtime_factor']:.1f} "
            f"| {r['robot_tick_us']:.1f} | {sh['firmware']:.0%} | {sh['network']:.0%} "
            f"| {sh['groundstation']:.0%} | {sh['world']:.0%} |"
        )
    lines.append("")
    load = res.get("load_average")
    if load:
        lines.append(f"Measured at a load average of {load[0]:.1f} (1 min) on {res.get('cpus', '?')} CPUs; "
                     "the machine is shared, so the numbers move with its load.")  # fmt: skip
        lines.append("")
    lines.append(f"Sweep throughput (9R3I, {res['sweep_run_s']:g} s runs, {res['sweep_workers']} workers): "
                 f"{res['sweep_runs_per_min']:.0f} runs/min over {res.get('sweep_runs', '?')} runs"
                 + (f", {res['sweep_steady_runs_per_min']:.0f} runs/min over {res['sweep_steady_runs']}."
                    if "sweep_steady_runs_per_min" in res else "."))  # fmt: skip
    return "\n".join(lines)


STEPS_BEGIN = "<!-- control-step table: generated by swarmcov bench --markdown-from; do not edit -->"
STEPS_END = "<!-- end of control-step table -->"
# The targets docs/performance.md holds the measurements to: (what, bound, "max" or "min").
TARGETS = {
    "lloyd_step_us": 10.0, "rafc_step_us": 15.0, "scat_step_us": 30.0, "firmware_tick_us": 5.0,
    "9r3i_x": 200.0, "100r2i_x": 20.0, "250r4i_x": 5.0, "sweep_runs_per_min": 2000.0,
}  # fmt: skip


def _verdict(met: bool) -> str:
    return "met" if met else "not met"


def control_step_markdown(res: dict) -> str:
    """The control-step and targets table of a ``swarmcov bench --json`` result, as Markdown."""
    T, step, ns = TARGETS, res["control_step_us"], res["compiled_step_ns"]
    rows = {r["scenario"]: r for r in res["scaling"]}
    x = res["sitl_realtime_factor"]
    ticks = [r["robot_tick_us"] for r in res["scaling"]]
    robots = [r["robots"] for r in res["scaling"]]
    small = rows["9r3i"]
    fw = small["share"]["firmware"] * small["robot_tick_us"]
    load = res.get("load_average") or [float("nan")]
    lines = [
        f"`swarmcov bench` measures; these are the figures of the run in `docs/bench.json` "
        f"({res.get('cpus', '?')} cores, load average {load[0]:.1f}; the machine is shared, so compare "
        "figures from one run):",
        "",
        "| what | measured | target |",
        "|---|---|---|",
    ]
    for ctl, label in (("lloyd", "Lloyd control step (node task, median)"), ("rafc", "RAFC control step"),
                       ("scat", "SCAT control step")):  # fmt: skip
        bound = T[f"{ctl}_step_us"]
        lines.append(f"| {label} | {step[ctl]:.1f} µs | ≤ {bound:g} µs ({_verdict(step[ctl] <= bound)}) |")
    lines += [
        "| compiled step alone, Lloyd / SCAT / RAFC | "
        f"{ns['lloyd'] / 1e3:.1f} / {ns['scat'] / 1e3:.1f} / {ns['rafc'] / 1e3:.1f} µs | |",
        "| RAFC/SCAT, node step / compiled step (same run) | "
        f"{res['ratios']['rafc_scat_step']:.2f} / {res['ratios']['rafc_scat_compiled']:.2f} | |",
        "| whole robot-tick in lockstep (firmware, network, ground station, world) | "
        f"{min(ticks):.0f}–{max(ticks):.0f} µs ({min(robots)}–{max(robots)} robots) | |",
        "| the firmware's whole control-rate work per robot-tick, Lloyd (the firmware share of 9R3I's "
        f"robot-tick) | ≈ {fw:.0f} µs ({small['share']['firmware']:.0%} of {small['robot_tick_us']:.1f} µs) "
        f"| ≤ {T['firmware_tick_us']:g} µs ({_verdict(fw <= T['firmware_tick_us'])}) |",
        f"| 9R3I lockstep with all MAVLink traffic | {x['9r3i']:.1f}× "
        f"| ≥ {T['9r3i_x']:g}× ({_verdict(x['9r3i'] >= T['9r3i_x'])}) |",
        f"| 100R2I / 250R4I lockstep | {x['100r2i']:.1f}× / {x['250r4i']:.1f}× "
        f"| ≥ {T['100r2i_x']:g}× / ≥ {T['250r4i_x']:g}× "
        f"({_verdict(x['100r2i'] >= T['100r2i_x'])} / {_verdict(x['250r4i'] >= T['250r4i_x'])}) |",
        f"| sweep throughput, 9R3I, {res['sweep_run_s']:g} s runs, {res['sweep_workers']} workers "
        f"| {res['sweep_runs_per_min']:.0f} runs/min "
        f"| ≥ {T['sweep_runs_per_min']:g} runs/min ({_verdict(res['sweep_runs_per_min'] >= T['sweep_runs_per_min'])}) |",
    ]
    if "sweep_steady_runs_per_min" in res:  # judged above on the short sweep; this one is context
        lines.append(f"| the same sweep with {res['sweep_steady_runs']} runs (start-up and warm-up spread over "
                     f"more runs) | {res['sweep_steady_runs_per_min']:.0f} runs/min | |")  # fmt: skip
    return "\n".join(lines)


def replace_block(text: str, table: str, begin: str = TABLE_BEGIN, end: str = TABLE_END) -> str:
    """``text`` with the lines between the markers ``begin`` and ``end`` replaced by ``table``."""
    try:
        a = text.index(begin) + len(begin)
        b = text.index(end, a)
    except ValueError:
        raise ValueError(f"no '{begin}' ... '{end}' block") from None
    return text[:a] + "\n" + table + "\n" + text[b:]


def replace_table(text: str, table: str) -> str:
    """``text`` with the lines between :data:`TABLE_BEGIN` and :data:`TABLE_END` replaced."""
    return replace_block(text, table)


def markdown_tables(res: dict) -> list[tuple[str, str, str]]:
    """Every table generated from a ``swarmcov bench --json`` result: (begin, end, Markdown)."""
    return [(TABLE_BEGIN, TABLE_END, scaling_markdown(res)), (STEPS_BEGIN, STEPS_END, control_step_markdown(res))]


def rewrite_page(text: str, res: dict) -> str:
    """``text`` with each generated table it holds rewritten from ``res`` (ValueError: none)."""
    blocks = [b for b in markdown_tables(res) if b[0] in text]
    if not blocks:
        raise ValueError(f"no '{TABLE_BEGIN}' or '{STEPS_BEGIN}' block")
    for begin, end, table in blocks:
        text = replace_block(text, table, begin, end)
    return text


def sweep_runs_per_min(scenario: str = "9r3i", run_s: float = 5.0, workers: int | None = None,
                       seeds: int = 2) -> tuple[float, int, int]:  # fmt: skip
    """Runs per minute of a small sweep (lloyd, loss 0 and 0.1, ``seeds`` seeds: 2 x seeds runs),
    worker start-up included; returns (rate, runs, workers used)."""
    spec = build_spec(scenario, ["lloyd"], {"loss": [0.0, 0.1]}, seeds=seeds, duration_s=run_s)
    n = workers or os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = run_sweep(spec, Path(tmp), workers=n, progress=False, figures=False)
        wall = time.perf_counter() - t0
    return 60.0 * res.ran / wall, res.ran, min(n, res.ran)


def bench(steps: int = 5000, duration_s: float = 10.0) -> dict:
    ctl = {c: round(control_step_us(c, steps), 3) for c in available_controllers()}
    compiled = {c: round(compiled_step_ns(c), 1) for c in available_controllers()}
    batched = {c: round(batched_tick_us(c), 3) for c in available_controllers()}
    telemetry = {m: {k: round(v, 3) for k, v in w.items()} for m, w in telemetry_task_us().items()}
    encoder = {m: round(v, 1) for m, v in encoder_ns().items()}
    receive = {k: round(v, 3) for k, v in receive_us().items()}
    rows = scaling(duration_s)
    rate, runs, workers = sweep_runs_per_min("9r3i", 5.0, seeds=8)
    # The same grid with 4x the seeds: the pool's start-up and warm-up spread over more runs.
    steady, steady_runs, _ = sweep_runs_per_min("9r3i", 5.0, seeds=32)
    ratio = {}
    if "rafc" in ctl and "scat" in ctl:
        ratio = {"rafc_scat_step": round(ctl["rafc"] / ctl["scat"], 3),
                 "rafc_scat_compiled": round(compiled["rafc"] / compiled["scat"], 3)}  # fmt: skip
    return {
        "load_average": [round(v, 2) for v in os.getloadavg()],  # at the end of the measurement
        "cpus": os.cpu_count(),
        "control_step_us": ctl,
        "compiled_step_ns": compiled,
        "batched_tick_us": batched,
        "ratios": ratio,
        "telemetry_task_us": telemetry,
        "encoder_ns": encoder,
        "receive_us": receive,
        "sitl_realtime_factor": {r["scenario"]: r["realtime_factor"] for r in rows},
        "robot_tick_us": {r["scenario"]: r["robot_tick_us"] for r in rows},
        "scaling": rows,
        "sweep_runs_per_min": round(rate, 1),
        "sweep_runs": runs,
        "sweep_run_s": 5.0,
        "sweep_workers": workers,
        "sweep_steady_runs_per_min": round(steady, 1),
        "sweep_steady_runs": steady_runs,
    }
