"""Command-line options of the Foxglove recording, the live server and the animation.

Shared by ``swarmcov run``, ``swarmcov sitl`` and ``swarmcov gcs``; light to import (the
Foxglove SDK is imported only when a run opens its channels).
"""

from __future__ import annotations

import argparse
import math

from groundstation.mcap import VizError

__all__ = ["VizError", "add_viz_args"]


def _finite(text: str) -> float:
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
    v = _finite(text)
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
