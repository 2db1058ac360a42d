"""The paper scenarios on the ideal vehicle and through a simulated PX4 that starts airborne.

``python -m sitl.app.airborne_compare [SCENARIO ...]`` runs, in this one process and back to
back per scenario (RAFC, the scenario's seed and duration, lockstep): the ideal vehicle
(eq. (1), the paper's); the same scenario with ``[vehicle] autopilot = "px4"`` and
``start = "airborne"`` (the companion firmware, the autopilot's velocity response
``tau_s`` 0.25 s, COV_RAMP_S 2 s); and that with COV_RAMP_S 0. It prints E_mean_last_half,
the time to 5 % of E(0) and the real-time factor of each, and the factor ratios. The numbers
behind the choice in docs/companion.md ("Paper scenarios").
"""

from __future__ import annotations

import json
import sys

from ..sim.lockstep import Simulation
from ..sim.world import RunOptions
from .runner import metrics_of
from ..sim.scenario import load, loads, read_text


def compare(name: str) -> dict:
    text, shown = read_text(name)
    if "\n[vehicle]\n" not in text:
        raise SystemExit(f"{shown}: no [vehicle] table to extend")
    air = loads(text.replace("\n[vehicle]\n", '\n[vehicle]\nautopilot = "px4"\nstart = "airborne"\n', 1), shown)
    row: dict = {}
    for kind, sc, params in (("ideal", load(name), {}), ("px4_airborne", air, {}),
                             ("px4_airborne_ramp0", air, {"COV_RAMP_S": 0.0})):  # fmt: skip
        res = Simulation(sc, RunOptions(controller="rafc", params=params)).run()
        m = metrics_of(res)
        row[kind] = {"E_mean_last_half": float(f"{m['E_mean_last_half']:.3g}"), "t_5pct_s": m["t_5pct_s"],
                     "realtime_factor": round(res.realtime_factor, 1)}  # fmt: skip
    ideal = row["ideal"]["realtime_factor"]
    row["rtf_ideal_over"] = {k: round(ideal / row[k]["realtime_factor"], 2) for k in ("px4_airborne", "px4_airborne_ramp0")}
    return row


def main(argv: list[str] | None = None) -> int:
    names = (argv if argv is not None else sys.argv[1:]) or ["5r1i", "5r2i", "9r3i"]
    for name in names:
        print(name, json.dumps(compare(name)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
