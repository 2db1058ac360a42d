"""What the Foxglove recording (``run.mcap``) costs a ``swarmcov run``.

``python -m sitl.app.recording_bench [SCENARIO ...] [--runs N] [--duration S]`` runs
``swarmcov run SCENARIO --no-figures`` (which records ``run.mcap``) and the same with
``--no-mcap``, alternated, each in a fresh process as a user runs it, ``N`` times each (default
3), and prints one JSON object per scenario: the real-time factor each run printed (the loop's,
``summary.json``'s ``realtime_factor``), their medians, ``ratio`` (recording over not) and
``mcap_share``, the recording's share of the loop's wall time (``1 - ratio``). Issue 11's
target for 9R3I: ``ratio >= 0.75``. Bad input (an unknown scenario, a run that fails) is one
line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any


def one_run(scenario: str, out: Path, mcap: bool, duration: float | None) -> float:
    """The real-time factor of one ``swarmcov run SCENARIO --no-figures`` in a new process."""
    cmd = [sys.executable, "-m", "sitl.app.cli", "run", scenario, "--no-figures", "--out", str(out)]
    if duration is not None:
        cmd += ["--duration", repr(duration)]
    if not mcap:
        cmd.append("--no-mcap")
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        lines = (done.stderr or done.stdout).strip().splitlines() or ["no output"]
        raise RuntimeError(f"{scenario}: {lines[-1]}")
    return float(json.loads((out / "summary.json").read_text())["realtime_factor"])


def measure(scenario: str, runs: int, duration: float | None = None) -> dict[str, Any]:
    """``runs`` runs with the recording and ``runs`` without, alternated (ABAB... then BABA...
    so neither side always runs first), with their medians and ratio."""
    with_mcap: list[float] = []
    without: list[float] = []
    with tempfile.TemporaryDirectory(prefix="swarmcov-recording-") as tmp:
        out = Path(tmp)
        for k in range(runs):
            for mcap in (True, False) if k % 2 == 0 else (False, True):
                (with_mcap if mcap else without).append(one_run(scenario, out, mcap, duration))
    m, n = statistics.median(with_mcap), statistics.median(without)
    return {"scenario": scenario, "duration_s": duration, "runs": runs,
            "realtime_factor_mcap": with_mcap, "realtime_factor_no_mcap": without,
            "median_mcap": round(m, 1), "median_no_mcap": round(n, 1),
            "ratio": round(m / n, 3), "mcap_share": round(1.0 - m / n, 3)}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.app.recording_bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("scenarios", nargs="*", default=["9r3i"], metavar="SCENARIO")
    ap.add_argument("--runs", type=int, default=3, help="runs with and without the recording (default 3)")
    ap.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    a = ap.parse_args(argv)
    if a.runs < 1:
        print("recording_bench: error: --runs must be at least 1", file=sys.stderr)
        return 2
    for sc in a.scenarios:
        try:
            print(json.dumps(measure(sc, a.runs, a.duration)), flush=True)
        except RuntimeError as e:
            print(f"recording_bench: error: {e}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
