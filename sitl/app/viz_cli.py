"""Command-line options of the Foxglove recording, the live server and the animation.

Shared by ``swarmcov run``, ``swarmcov sitl`` and ``swarmcov gcs``; light to import (the
Foxglove SDK is imported only when a run opens its channels).
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys

from groundstation.mcap import VizError

__all__ = ["VizError", "add_viz_args", "fault_schedule", "finite_float", "open_viz"]


def finite_float(text: str) -> float:
    """argparse type: a finite number (not nan, not inf)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def _live_port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {text!r}") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"port must be in 0..65535, got {v}")
    return v


def _pace(text: str) -> float:
    v = finite_float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a rate >= 0 (0: as fast as it runs), got {text!r}")
    return v


def add_viz_args(p: argparse.ArgumentParser, lockstep: bool = True) -> None:
    """--no-mcap and --live [PORT] (and, for lockstep runs, --live-pace and --animate)."""
    p.add_argument("--no-mcap", action="store_true", help="do not write run.mcap (Foxglove recording)")
    p.add_argument("--live", type=_live_port, nargs="?", const=8765, default=None, metavar="PORT",
                   help="serve the run to Foxglove on ws://localhost:PORT (default 8765)")  # fmt: skip
    if lockstep:
        p.add_argument("--live-pace", type=_pace, default=1.0, metavar="RATE",
                       help="with --live, a lockstep run at RATE x real time (default 1; 0: as fast as it runs)")  # fmt: skip
        p.add_argument("--animate", action="store_true",
                       help="write figures/run.gif (and run.mp4 with ffmpeg): snapshots over time with E(t)")  # fmt: skip


def mcap_path(out: pathlib.Path, resume: bool = False) -> pathlib.Path:
    """``out/run.mcap``; for a ground station that resumes (``--resume``), the first of
    ``run-2.mcap``, ``run-3.mcap``, ... not there yet, so an earlier session's recording is
    kept (an MCAP file cannot be appended to; Foxglove opens several files as one)."""
    path = out / "run.mcap"
    k = 2
    while resume and path.exists():
        path = out / f"run-{k}.mcap"
        k += 1
    return path


def open_viz(domain, out: pathlib.Path, a: argparse.Namespace, lockstep: bool = False):
    """The run's Foxglove channels over Q (``domain``): ``run.mcap`` in ``out`` (unless
    ``--no-mcap``) and, with ``--live [PORT]``, a live server (a lockstep run paced by
    ``--live-pace``). None when neither is wanted, or, for the recording alone, when the
    Foxglove SDK is missing (one line on stderr says how to get it). ``--live`` without the
    SDK raises VizError. Light: ``swarmcov gcs`` calls it before it starts listening."""
    mcap = not getattr(a, "no_mcap", False)
    live = getattr(a, "live", None)
    if not mcap and live is None:
        return None
    from groundstation.mcap import foxglove_missing, open_channels

    missing = foxglove_missing()
    if missing is not None:
        if live is not None:
            raise VizError(f"--live: {missing}")
        print(f"swarmcov: no run.mcap: {missing}", file=sys.stderr)
        return None
    ch = open_channels(domain, mcap_path(out, getattr(a, "resume", False)) if mcap else None, live)
    if live is not None:
        print(f"swarmcov: Foxglove live on ws://localhost:{ch.live.port}", file=sys.stderr)
        if lockstep:
            from groundstation.foxglove_live import Pacer

            ch.pacer = Pacer(getattr(a, "live_pace", 1.0))
    return ch


def fault_schedule(plan) -> list[dict]:
    """The faults of a run (a plan with ``.faults``, each with ``kind``, ``sysid``, ``t_s``,
    ``duration_s`` and ``spec()``, as in ``sitl/sim/faults.py``) as
    :meth:`groundstation.mcap.SwarmChannels.schedule_faults` takes them. A ``join`` is in
    force before its time (the robot has not booted yet); None gives none."""
    out = []
    for f in getattr(plan, "faults", None) or []:
        if f.kind == "join":
            start, end = 0.0, f.t_s
        else:
            start, end = f.t_s, None if f.duration_s is None else f.t_s + f.duration_s
        out.append({"spec": f.spec(), "kind": f.kind, "sysid": f.sysid, "start_s": start, "end_s": end})
    return out
