"""The numbers a run is judged by: ``summary.json`` (runner) and ``sweep.csv`` (sweep) share them.

Light to import (numpy and the run's result type only), so a sweep worker does not pull in
what writing a run's files needs (figures, the real-time swarm, pymavlink's connections).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..sim.world import RunResult


def time_to_fraction(t_s: np.ndarray, E: np.ndarray, fraction: float) -> float | None:
    """First sample time at which E falls to ``fraction`` of E(0), or None if it never does."""
    hit = np.flatnonzero(E <= fraction * E[0])
    return float(t_s[hit[0]]) if len(hit) else None


def metrics_of(res: RunResult) -> dict[str, Any]:
    """The numbers a run is judged by (summary.json and sweep.csv share them)."""
    half = len(res.E_true) // 2
    gap = np.abs(res.E_reported - res.E_true)
    return {
        "E0": res.E0,
        "E_final": float(res.E_true[-1]),
        "E_reported_final": float(res.E_reported[-1]),
        "E_mean_last_half": float(np.mean(res.E_true[half:])),
        # What the swarm believes against the truth: robots that compute their cells
        # from stale or missing neighbours report an E_i that is not the real one.
        "E_gap_mean_last_half": float(np.mean(gap[half:])),
        "E_gap_final": float(gap[-1]),
        "t_5pct_s": time_to_fraction(res.t_s, res.E_true, 0.05),
        "loss_measured": float(res.link["all"]["loss"]),
    }
