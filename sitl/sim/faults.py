"""Faults the simulator applies to robots, radios and the ground station.

A fault is an event on the world, never a special case inside a law: the
simulator withholds a robot's ticks, its position, its detections or its
transmissions, or the ground station's input, for a while. Specs (the ``--fault``
flag, one per fault; ``[[faults]]`` tables in a scenario):

    death:SYSID@T        the robot stops at T s: no radio, no motion, for good
    join:SYSID@T         the robot boots at T s (before: no radio, no motion)
    gps:SYSID@T+D        its own position is lost for D s
    radio:SYSID@T+D      its transmitter is silent for D s (its receiver is alive)
    detect:SYSID@T+D     no intruder detections for D s
    autopilot:SYSID@T+D  its autopilot goes silent for D s (a simulated autopilot only)
    gcs@T+D              the ground station is down for D s (lockstep: it neither
                         receives nor samples; real time: its process is killed and
                         restarted)

``recover_s`` of a fault (summary.json): the time from the fault (from its end,
for one with a duration) until E_true over the live robots settles for good
within 10 % of its mean over the last second of the run, or within 1e-3 E(0),
whichever is larger; None if it never does.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from .trajectories import ScenarioError

KINDS = ("death", "join", "gps", "radio", "detect", "autopilot", "gcs")
_LASTING = ("gps", "radio", "detect", "autopilot", "gcs")  # need +D
_SPEC = re.compile(r"^(?P<kind>[a-z]+)(?::(?P<sysid>\d+))?@(?P<t>[0-9.eE+-]+?)(?:\+(?P<d>[0-9.eE+-]+))?$")


@dataclass(frozen=True)
class Fault:
    kind: str
    sysid: int | None  # None: the ground station
    t_s: float
    duration_s: float | None = None  # None: for good (death) or an instant (join)

    @property
    def end_s(self) -> float:
        return self.t_s + (self.duration_s or 0.0)

    def spec(self) -> str:
        who = "" if self.sysid is None else f":{self.sysid}"
        dur = "" if self.duration_s is None else f"+{self.duration_s:g}"
        return f"{self.kind}{who}@{self.t_s:g}{dur}"


def _check(kind: str, sysid: int | None, t_s: float, dur: float | None, where: str) -> Fault:
    if kind not in KINDS:
        raise ScenarioError(f"{where}: unknown fault kind {kind!r} (one of: {', '.join(KINDS)})")
    if kind == "gcs":
        if sysid is not None:
            raise ScenarioError(f"{where}: a gcs fault names no sysid (gcs@T+D)")
    elif sysid is None or not 1 <= sysid <= 250:
        raise ScenarioError(f"{where}: {kind} needs a robot sysid 1..250 ({kind}:SYSID@T...)")
    if not (math.isfinite(t_s) and t_s >= 0):
        raise ScenarioError(f"{where}: fault time must be a finite number of seconds >= 0, got {t_s}")
    if kind in _LASTING:
        if dur is None or not (math.isfinite(dur) and dur > 0):
            raise ScenarioError(f"{where}: {kind} needs a duration > 0 ({kind}{'' if kind == 'gcs' else ':SYSID'}@T+D)")
    elif dur is not None:
        raise ScenarioError(f"{where}: {kind} takes no duration ({kind}:SYSID@T)")
    return Fault(kind, sysid, float(t_s), None if dur is None else float(dur))


def parse_spec(text: str, where: str = "--fault") -> Fault:
    """One ``--fault`` spec (see the module doc); ScenarioError on anything else."""
    m = _SPEC.match(text.strip())
    if m is None:
        raise ScenarioError(f"{where}: bad fault spec {text!r} (e.g. death:5@5, gps:2@4+3, gcs@5+2)")
    try:
        t = float(m["t"])
        d = None if m["d"] is None else float(m["d"])
    except ValueError:
        raise ScenarioError(f"{where}: bad number in fault spec {text!r}") from None
    return _check(m["kind"], None if m["sysid"] is None else int(m["sysid"]), t, d, where)


def parse_table(items: Any, where: str) -> list[Fault]:
    """``[[faults]]``: tables with ``kind``, ``sysid`` (not for gcs), ``t_s``, ``duration_s``."""
    if not isinstance(items, list):
        raise ScenarioError(f"{where}: expected an array of tables ([[faults]])")
    out = []
    for i, d in enumerate(items):
        w = f"{where}[{i}]"
        if not isinstance(d, dict):
            raise ScenarioError(f"{w}: expected a table")
        extra = set(d) - {"kind", "sysid", "t_s", "duration_s"}
        if extra:
            raise ScenarioError(f"{w}: unknown key(s) {', '.join(sorted(extra))}")
        kind, sysid, t, dur = d.get("kind"), d.get("sysid"), d.get("t_s"), d.get("duration_s")
        if not isinstance(kind, str):
            raise ScenarioError(f"{w}.kind: expected a string")
        for key, v in (("sysid", sysid), ("t_s", t), ("duration_s", dur)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise ScenarioError(f"{w}.{key}: expected a number")
        if sysid is not None and not float(sysid).is_integer():
            raise ScenarioError(f"{w}.sysid: expected an integer")
        if t is None:
            raise ScenarioError(f"{w}.t_s: required")
        out.append(_check(kind, None if sysid is None else int(sysid), float(t),
                          None if dur is None else float(dur), w))  # fmt: skip
    return out


class FaultPlan:
    """The faults of one run, asked per robot index (sysid - 1) and world time (µs)."""

    def __init__(self, faults: list[Fault], n_robots: int) -> None:
        for f in faults:
            if f.sysid is not None and f.sysid > n_robots:
                raise ScenarioError(f"fault {f.spec()}: no robot {f.sysid} (the scenario has {n_robots})")
        self.faults = list(faults)
        self.n = n_robots
        self._win: dict[tuple[str, int | None], list[tuple[int, int]]] = {}
        for f in faults:
            a = round(f.t_s * 1e6)
            b = 2**62 if f.duration_s is None else round(f.end_s * 1e6)
            if f.kind == "join":
                a, b = -(2**62), a  # not yet booted
            key = ("dead" if f.kind in ("death", "join") else f.kind, None if f.sysid is None else f.sysid - 1)
            self._win.setdefault(key, []).append((a, b))

    def _active(self, kind: str, i: int | None, t_us: int) -> bool:
        w = self._win.get((kind, i))
        return w is not None and any(a <= t_us < b for a, b in w)

    def alive(self, i: int, t_us: int) -> bool:
        return not self._active("dead", i, t_us)

    def alive_mask(self, t_us: int) -> np.ndarray:
        return np.array([self.alive(i, t_us) for i in range(self.n)], dtype=bool)

    def gps_ok(self, i: int, t_us: int) -> bool:
        return not self._active("gps", i, t_us)

    def radio_ok(self, i: int, t_us: int) -> bool:
        return not self._active("radio", i, t_us)

    def detect_ok(self, i: int, t_us: int) -> bool:
        return not self._active("detect", i, t_us)

    def autopilot_ok(self, i: int, t_us: int) -> bool:
        return not self._active("autopilot", i, t_us)

    def gcs_ok(self, t_us: int) -> bool:
        return not self._active("gcs", None, t_us)

    def touches_robot(self, i: int) -> bool:
        return any(f.sysid == i + 1 for f in self.faults)

    def of_robot(self, i: int, kinds: tuple[str, ...] = KINDS) -> list[Fault]:
        """Robot i's faults of these kinds, in time order."""
        return sorted((f for f in self.faults if f.sysid == i + 1 and f.kind in kinds), key=lambda f: f.t_s)

    def boot_us(self, i: int) -> int:
        """When robot i boots (µs): its latest join, else 0."""
        return max((round(f.t_s * 1e6) for f in self.of_robot(i, ("join",))), default=0)

    def death_us(self, i: int) -> int | None:
        """When robot i dies for good (µs), None if it never does."""
        return min((round(f.t_s * 1e6) for f in self.of_robot(i, ("death",))), default=None)

    def summary(self, t_s: np.ndarray, E_true: np.ndarray) -> list[dict[str, Any]]:
        """summary.json ``faults``: each fault with its ``recover_s``."""
        return [{"kind": f.kind, "sysid": f.sysid, "t_s": f.t_s, "duration_s": f.duration_s,
                 "recover_s": recover_s(t_s, E_true, f.end_s)} for f in self.faults]  # fmt: skip


def recover_s(t_s: np.ndarray, E: np.ndarray, t0: float) -> float | None:
    """Time from ``t0`` until E settles for good within max(10 % of its mean over the last
    second, 1e-3 E(0)) of that mean; None if it never does (or the run ends before t0)."""
    t_s, E = np.asarray(t_s, float), np.asarray(E, float)
    if len(E) == 0 or t_s[-1] < t0:
        return None
    ref = float(np.mean(E[t_s >= t_s[-1] - 1.0]))
    band = max(0.1 * abs(ref), 1e-3 * float(E[0]))
    after = np.flatnonzero(t_s >= t0)
    out = np.flatnonzero(~(np.abs(E[after] - ref) <= band))  # NaN counts as outside
    if len(out) == 0:
        return 0.0
    last = after[out[-1]]
    if last + 1 >= len(E):
        return None
    return round(float(t_s[last + 1] - t0), 3)
