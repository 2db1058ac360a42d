"""A run is a pure function of its seed, across processes too.

Python randomises the hash of str and bytes per process (PYTHONHASHSEED), so a set
or dict keyed by strings iterated inside the simulator, the firmware or the ground
station would order work differently in another process. Two processes with
different hash seeds must therefore write the same bytes. 9R3I: nine robots over
divisors of 100 Hz, so several robots send on the same tick (e.g. sysids 1 and 6
at 20 Hz) and tie-breaking in the event queue is exercised.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
FILES = ("telemetry.tlog", "coverage.csv", "truth.csv")


def _run(out: pathlib.Path, hashseed: str, extra: list[str]) -> None:
    env = dict(os.environ, PYTHONHASHSEED=hashseed)
    cmd = [sys.executable, "-m", "sitl.app.cli", "run", *extra, "--no-figures", "--out", str(out)]
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]


@pytest.mark.parametrize(
    "extra",
    [
        ["9r3i", "--duration", "2", "--seed", "11", "--noise", "0.01", "--detect-noise", "0.02"],
        # every netem stage that draws, a shared radio queue, and a range
        ["9r3i-lossy", "--duration", "2", "--jitter", "4", "--latency", "8", "--duplicate", "0.05",
         "--reorder", "0.1", "--corrupt", "0.02", "--range", "4"],
    ],
    ids=["9r3i", "9r3i-lossy-all-stages"],
)
def test_two_processes_with_different_hash_seeds_write_identical_bytes(tmp_path, extra):
    # Given one scenario and seed run in two processes whose str/bytes hashes differ
    a, b = tmp_path / "a", tmp_path / "b"
    _run(a, "1", extra)
    _run(b, "2024", extra)
    # Then the tlog and both CSVs are byte for byte the same
    for name in FILES:
        da, db = (a / name).read_bytes(), (b / name).read_bytes()
        assert len(da) > 500, name  # a 2 s run: 21 samples at least
        assert da == db, f"{name} differs between PYTHONHASHSEED=1 and 2024"
