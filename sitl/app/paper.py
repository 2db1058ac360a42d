"""``swarmcov paper``: the paper's experiments, rerun and reported as measured.

Runs 5R1I, 5R2I and 9R3I with Lloyd (eq. (7)), SCAT ("Method I", eq. (18)) and
RAFC ("Method II", eq. (21)) through the whole SITL, then writes:

* ``fig1_5r1i.png``, ``fig2_5r2i.png``, ``fig3_9r3i.png``: snapshots with RAFC
  (Figs. 1-3 analogues);
* ``fig4_9r3i_error.png``: E_true(t) of SCAT and RAFC on 9R3I with E(0) e^(-kt);
* ``paper.md``: per scenario and controller, E_true at fixed times, time to 1 % of
  E(0), mean E_true over the last half, the control-step cost (all three
  controllers measured in the same process, one after the other), the two
  headline claims tested with the numbers, and a robustness table (noise and
  disturbance on 9R3I).

Nothing in ``paper.md`` is typed in: every number comes from this run.
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass

import numpy as np

from firmware.control import available_controllers
from firmware.params import ParamTable

from ..sim.lockstep import Simulation
from ..sim.world import RunOptions, RunResult
from .runner import SNAPSHOT_TIMES
from ..sim.scenario import Scenario, load
from .timing import compiled_step_ns, control_step_us

SCENARIOS = ("5r1i", "5r2i", "9r3i")
REPORT_TIMES = (0.1, 0.5, 1.0, 2.0, 5.0)
NOISE_LEVELS = (0.0, 0.01, 0.05)
DISTURBANCE = 0.1
SIMILAR = 3.0  # "very similar": mean errors within this factor of each other
MUCH_LOWER = 0.5  # "much lower": RAFC costs at most this fraction of SCAT
FRESH_PARAMS = {"COM_COV_HZ": 100, "COM_POS_HZ": 100}


@dataclass
class Row:
    scenario: str
    controller: str
    result: RunResult

    @property
    def E0(self) -> float:
        return self.result.E0

    def E_at(self, t: float) -> float:
        i = int(np.argmin(np.abs(self.result.t_s - t)))
        return float(self.result.E_true[i])

    def t_below(self, frac: float) -> float:
        hit = np.nonzero(self.result.E_true < frac * self.E0)[0]
        return float(self.result.t_s[hit[0]]) if len(hit) else math.inf

    def mean_last_half(self) -> float:
        E = self.result.E_true
        return float(np.mean(E[len(E) // 2 :]))


def _k_of(sc: Scenario, controller: str) -> float | None:
    key = {"scat": "SCAT_K", "rafc": "RAFC_K"}.get(controller)
    if key is None:
        return None
    return float(ParamTable(sc.params).get(key))


def _fmt(x: float) -> str:
    return "never" if not math.isfinite(x) else f"{x:.3g}"


def run_paper(out: pathlib.Path, duration_s: float = 10.0, progress=print) -> dict:
    from groundstation import figures

    out.mkdir(parents=True, exist_ok=True)
    ctls = available_controllers()
    rows: dict[tuple[str, str], Row] = {}
    for name in SCENARIOS:
        sc = load(name)
        for c in ctls:
            progress(f"run {name} {c}")
            rows[(name, c)] = Row(name, c, Simulation(sc, RunOptions(controller=c, duration_s=duration_s)).run())
    progress("control-step cost")
    cost_us = {c: control_step_us(c, steps=3000) for c in ctls}
    cost_ns = {c: compiled_step_ns(c) for c in ctls}
    progress("robustness")
    robust: dict[tuple[str, str], float] = {}
    sc9 = load("9r3i")
    for c in ctls:
        for noise in NOISE_LEVELS:
            r = rows[("9r3i", c)] if noise == 0.0 else Row("9r3i", c, Simulation(
                sc9, RunOptions(controller=c, duration_s=duration_s, noise_m=noise)).run())  # fmt: skip
            robust[(c, f"noise {noise:g} m")] = r.mean_last_half()
        r = Row("9r3i", c, Simulation(sc9, RunOptions(controller=c, duration_s=duration_s,
                                                        disturbance_mps=DISTURBANCE)).run())  # fmt: skip
        robust[(c, f"disturbance {DISTURBANCE:g} m/s")] = r.mean_last_half()

    # Figures 1-4.
    fresh = None
    if "scat" in ctls:  # SCAT with its neighbours' data at the control rate, for reference
        progress("scat with 100 Hz neighbour data")
        fresh = Row("9r3i", "scat", Simulation(sc9, RunOptions(controller="scat", duration_s=duration_s,
                                                               params=FRESH_PARAMS)).run())  # fmt: skip
    progress("figures")
    fig_names = {"5r1i": "fig1_5r1i.png", "5r2i": "fig2_5r2i.png", "9r3i": "fig3_9r3i.png"}
    main = "rafc" if "rafc" in ctls else ctls[-1]
    for name, fname in fig_names.items():
        res = rows[(name, main)].result
        snaps = [t for t in SNAPSHOT_TIMES if t <= res.duration_s + 1e-9]
        figures.plot_snapshots(out / fname, load(name).domain, res.t_s, res.robot_xy, res.intruder_xy, snaps,
                               f"{name.upper()} {main}")  # fmt: skip
    series = {}
    for c, label in (("scat", "Method I (SCAT, eq. (18))"), ("rafc", "Method II (RAFC, eq. (21))")):
        if (("9r3i", c)) in rows:
            r = rows[("9r3i", c)].result
            series[label] = (r.t_s, r.E_true)
    k9 = _k_of(sc9, "rafc") or 20.0
    figures.plot_error(out / "fig4_9r3i_error.png", series, k9, rows[("9r3i", main)].E0,
                       f"9R3I coverage error, bound E(0) e^(-{k9:g} t)")  # fmt: skip

    md = _report(rows, ctls, cost_us, cost_ns, robust, duration_s, fresh)
    (out / "paper.md").write_text(md)
    return {"rows": {f"{s}/{c}": r.mean_last_half() for (s, c), r in rows.items()}, "cost_us": cost_us,
            "cost_ns": cost_ns}  # fmt: skip


def _report(rows, ctls, cost_us, cost_ns, robust, duration_s, fresh=None) -> str:
    L = ["# The paper's experiments, as measured by swarmcov", ""]
    L += [f"Every number below comes from one `swarmcov paper` run ({duration_s:g} s per scenario, "
          "lockstep SITL over simulated MAVLink, default seed). E is E_true: eq. (10) computed by the "
          "ground station from true positions with its own geometry. Q = [-2.5, 2.5]^2 and the intruder "
          "paths are our choices (the paper states neither; see the scenario files).", ""]  # fmt: skip
    L += ["Control-step cost: median over 3000 calls of the node's control task (Python call plus "
          "compiled kernel), and the compiled step alone (median of 7 batches of 2000 steps in "
          "compiled code), robot 4 of 9R3I, measured one controller after the other in this process.", ""]
    for name in SCENARIOS:
        L += [f"## {name.upper()}", ""]
        head = "| controller | E(0) | " + " | ".join(f"E({t:g} s)" for t in REPORT_TIMES)
        head += " | t(E < 1% E0) s | mean E, last half | step µs | compiled step ns |"
        L += [head, "|" + "---|" * (len(REPORT_TIMES) + 6)]
        for c in ctls:
            r = rows[(name, c)]
            cells = [c, f"{r.E0:.3f}", *[f"{r.E_at(t):.3g}" for t in REPORT_TIMES], _fmt(r.t_below(0.01)),
                     f"{r.mean_last_half():.3g}", f"{cost_us[c]:.2f}", f"{cost_ns[c]:.0f}"]  # fmt: skip
            L.append("| " + " | ".join(cells) + " |")
        L.append("")
    # The claims.
    L += ["## The paper's two claims", ""]
    if "scat" in ctls and "rafc" in ctls:
        ratios = {n: rows[(n, "rafc")].mean_last_half() / rows[(n, "scat")].mean_last_half() for n in SCENARIOS}
        similar = all(1.0 / SIMILAR <= q <= SIMILAR for q in ratios.values())
        off = [f"{n.upper()} (RAFC {'lower' if q < 1 else 'higher'} by {max(q, 1 / q):.3g}x)"
               for n, q in ratios.items() if not 1.0 / SIMILAR <= q <= SIMILAR]  # fmt: skip
        L += ["**1. Method II's coverage error is very similar to Method I's.** Ratio of mean E over the "
              "last half, RAFC/SCAT: " + ", ".join(f"{n.upper()} {q:.3g}" for n, q in ratios.items())
              + f". Criterion: within a factor {SIMILAR:g} on every scenario. "
              + ("**Holds.**" if similar else "**Does not hold** on " + ", ".join(off) + ".")]
        L += ["", "SCAT needs its neighbours' centroids C_j (eq. (14)); they arrive in COVERAGE_STATE at "
              "COM_COV_HZ (10 Hz by default), so its boundary term works with centroids up to 100 ms old "
              "while RAFC needs none."]
        if fresh is not None:
            q = rows[("9r3i", "rafc")].mean_last_half() / fresh.mean_last_half()
            L += [f"With COM_COV_HZ = COM_POS_HZ = 100 (neighbour data every control step), SCAT's mean E "
                  f"over the last half on 9R3I is {fresh.mean_last_half():.3g} (time to 1 % of E(0) "
                  f"{_fmt(fresh.t_below(0.01))} s); RAFC/SCAT is then {q:.3g}."]
        t_s = {n: (rows[(n, "scat")].t_below(0.01), rows[(n, "rafc")].t_below(0.01)) for n in SCENARIOS}
        L += ["", "Time to 1 % of E(0), SCAT vs RAFC: "
              + ", ".join(f"{n.upper()} {_fmt(a)} s vs {_fmt(b)} s" for n, (a, b) in t_s.items()) + "."]
        q_us = cost_us["rafc"] / cost_us["scat"]
        q_ns = cost_ns["rafc"] / cost_ns["scat"]
        much = q_ns <= MUCH_LOWER
        L += ["", f"**2. Method II's computation is much lower.** RAFC/SCAT control-step cost: {q_ns:.2f} "
              f"for the compiled step ({cost_ns['rafc']:.0f} ns vs {cost_ns['scat']:.0f} ns), {q_us:.2f} "
              f"with the Python call ({cost_us['rafc']:.2f} µs vs {cost_us['scat']:.2f} µs). Criterion: at most "
              f"{MUCH_LOWER:g} for the compiled step. " + ("**Holds.**" if much else "**Does not hold**: ")
              + ("" if much else "both laws share the cell clipping and the cell moments (eqs. (4)–(6)), which "
                 "dominate; RAFC saves SCAT's boundary integrals (eqs. (14)–(16)) and the density-rate term F_i "
                 "(eq. (12)), and Lloyd's cost "
                 f"({cost_ns.get('lloyd', float('nan')):.0f} ns) is the floor both sit on.")]  # fmt: skip
    else:
        L += ["SCAT or RAFC is not available in this build; the claims cannot be tested."]
    L += ["", "## Robustness (9R3I): mean E_true over the last half", ""]
    conds = [f"noise {n:g} m" for n in NOISE_LEVELS] + [f"disturbance {DISTURBANCE:g} m/s"]
    L += ["| controller | " + " | ".join(conds) + " |", "|" + "---|" * (len(conds) + 1)]
    for c in ctls:
        L.append("| " + " | ".join([c, *[f"{robust[(c, k)]:.3g}" for k in conds]]) + " |")
    L += ["", "Noise is own-position measurement noise (1 sigma per axis) fed to every robot each "
          "control step; the disturbance is an additive Gauss-Markov velocity (1 s time constant).", ""]
    L += ["Figures: `fig1_5r1i.png`, `fig2_5r2i.png`, `fig3_9r3i.png` (RAFC snapshots), "
          "`fig4_9r3i_error.png` (SCAT and RAFC on 9R3I with E(0) e^(-kt)).", ""]
    return "\n".join(L)
