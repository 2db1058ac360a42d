"""The command-line link flags of ``swarmcov run`` and ``swarmcov sweep``.

``--loss``, ``--latency`` ... (and ``--ge``) override a scenario's ``[links]`` for every
link (the top layer of sitl/sim/links.py); :func:`cli_overrides` turns the parsed flags
into the :class:`~protocol.netem.NetemConfig` fields a run takes (``RunOptions.links``).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Any

from protocol.netem import NetemConfig

from ..sim.trajectories import ScenarioError


@dataclass(frozen=True)
class LinkFlag:
    """One command-line link flag: ``--flag`` sets ``field`` for every link."""

    flag: str
    field: str
    column: str  # sweep.csv column name
    metavar: str
    help: str


#: Command-line flags of ``swarmcov run`` and ``swarmcov sweep`` (sweep: comma lists).
LINK_FLAGS: tuple[LinkFlag, ...] = (
    LinkFlag("loss", "loss", "loss", "P", "independent loss probability, every link"),
    LinkFlag("latency", "delay_ms", "latency_ms", "MS", "one-way delay, ms"),
    LinkFlag("jitter", "jitter_ms", "jitter_ms", "MS", "delay jitter, ms (uniform unless the scenario says)"),
    LinkFlag("rate", "rate_bps", "rate_bps", "BPS", "radio bit rate, bit/s (0: unlimited)"),
    LinkFlag("range", "range_m", "range_m", "M", "no delivery between robots farther apart than M metres"),
    LinkFlag("duplicate", "duplicate", "duplicate", "P", "duplicate probability"),
    LinkFlag("reorder", "reorder", "reorder", "P", "netem reorder probability (needs a latency)"),
    LinkFlag("corrupt", "corrupt", "corrupt", "P", "probability of one flipped bit (the frame fails its CRC)"),
)


def _flag_value(lf: LinkFlag, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    try:
        NetemConfig().with_overrides({lf.field: v}, lf.field)
    except ValueError as exc:
        # reorder alone needs a delay: that is checked with the scenario's layers
        if lf.field != "reorder" or not 0.0 <= v <= 1.0:
            raise argparse.ArgumentTypeError(str(exc).split(": ", 1)[-1]) from None
    if lf.field == "rate_bps" and v.is_integer():
        return int(v)
    return v


def flag_type(lf: LinkFlag, many: bool = False):
    """argparse ``type=`` for a link flag: one value, or a comma list when ``many``."""

    def one(text: str) -> float:
        return _flag_value(lf, text)

    def lst(text: str) -> list[float]:
        parts = [p.strip() for p in text.split(",")]
        if not parts or any(not p for p in parts):
            raise argparse.ArgumentTypeError(f"expected a comma-separated list of numbers, got {text!r}")
        vals = [_flag_value(lf, p) for p in parts]
        if len(set(vals)) != len(vals):
            raise argparse.ArgumentTypeError(f"repeated value in {text!r}")
        return vals

    for f in (one, lst):
        f.__name__ = f"--{lf.flag} value"
    return lst if many else one


def ge_type(text: str) -> list[float]:
    """``--ge P,R,1-H,1-K`` (1 to 4 probabilities, netem's defaults for the rest)."""
    try:
        vals = [float(p) for p in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected P,R,1-H,1-K (probabilities), got {text!r}") from None
    try:
        NetemConfig(ge=vals)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return vals


def add_link_flags(p: argparse.ArgumentParser, many: bool = False) -> None:
    """Add ``--loss``, ``--ge``, ``--latency`` ... to a subcommand (``many``: comma lists)."""
    g = p.add_argument_group("links (override the scenario's [links] for every link)")
    for lf in LINK_FLAGS:
        extra = " (comma list: a sweep axis)" if many else ""
        g.add_argument(f"--{lf.flag}", type=flag_type(lf, many), metavar=lf.metavar + (",..." if many else ""),
                       help=lf.help + extra)  # fmt: skip
    g.add_argument("--ge", type=ge_type, metavar="P,R,1-H,1-K",
                   help="Gilbert-Elliott loss (netem gemodel), every link")  # fmt: skip


def cli_overrides(a: argparse.Namespace) -> dict[str, Any]:
    """The NetemConfig fields set by the link flags of ``a`` (absent flags: not set)."""
    out: dict[str, Any] = {}
    for lf in LINK_FLAGS:
        v = getattr(a, lf.flag, None)
        if v is not None:
            out[lf.field] = v
    ge = getattr(a, "ge", None)
    if ge is not None:
        if "loss" in out:
            raise ScenarioError("--loss and --ge are exclusive (netem has one loss model)")
        out["ge"] = list(ge)
    if out.get("range_m") == math.inf:
        out["range_m"] = None
    return out
