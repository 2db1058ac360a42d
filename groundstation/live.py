"""The ground station as its own program: listen to a live swarm, write what ``swarmcov run`` writes.

It hears only MAVLink: every frame goes to ``telemetry.tlog`` (µs since the program
started), the robots' reported E_i are summed into ``E_reported``, and at
``sample_hz`` the ground station evaluates eq. (10) with its own geometry at the
positions the robots report (COVERAGE_STATE ``pos_x``/``pos_y``, the estimate each
control step used). Without the simulator there is no truth: the ``E_true`` column
of ``coverage.csv`` is that *E from reported positions*. Intruders are not on the
radio, so its density is the background of eq. (47) (``base``, no intruder
Gaussians) unless intruder positions are given. The reported positions are written
to ``positions.csv`` (the ``truth.csv`` columns), and figures like ``swarmcov run``'s.

With ``signing`` it verifies every frame (link id 0, the wall clock as its signing
clock): unsigned, badly signed and replayed frames are counted in the summary's
``signing`` section and neither logged nor used.
"""

from __future__ import annotations

import json
import math
import pathlib
import time
from collections.abc import Callable

import numpy as np

from protocol import mavlink_swarmcov as mavlink
from protocol.codec import wire_index
from protocol.signing import GCS_LINK_ID, SigningConfig
from protocol.transport import open_link

from .station import GroundStation, Mission, Sink, wall_epoch_us

_COV = mavlink.MAVLINK_MSG_ID_COVERAGE_STATE
_COV_X = wire_index(mavlink.MAVLink_coverage_state_message, "pos_x")
_COV_Y = wire_index(mavlink.MAVLink_coverage_state_message, "pos_y")
_HB = mavlink.MAVLINK_MSG_ID_HEARTBEAT
_MAX_SYSID = 250  # robots; 255 and other ground stations are not drawn


class _Heard:
    """What the live station has heard: each robot's last reported position and its
    heartbeats, and the samples taken (time, E at the reported positions, E_reported)."""

    def __init__(self) -> None:
        self.pos: dict[int, tuple[float, float]] = {}
        self.heartbeats: dict[int, int] = {}
        self.t_s: list[float] = []
        self.rows: list[dict[int, tuple[float, float]]] = []
        self.E_true: list[float] = []
        self.E_rep: list[float] = []

    def hear(self, frames) -> None:
        """Frames the station accepted (verified, when signed): heartbeats and positions."""
        for fr in frames:
            if fr.sysid > _MAX_SYSID:
                continue
            if fr.msgid == _HB:
                self.heartbeats[fr.sysid] = self.heartbeats.get(fr.sysid, 0) + 1
            elif fr.msgid == _COV and fr.fields is not None:
                x, y = fr.fields[_COV_X], fr.fields[_COV_Y]
                if math.isfinite(x) and math.isfinite(y):
                    self.pos[fr.sysid] = (x, y)

    def sample(self, gs: GroundStation, t_s: float) -> None:
        """A coverage.csv row: eq. (10) at the reported positions, and E_reported."""
        ids = sorted(self.pos)
        xy = np.array([self.pos[i] for i in ids], dtype=float).reshape(-1, 2)
        self.E_true.append(gs.sample(t_s, xy, np.zeros((0, 2)), ids).E_true if ids else math.nan)
        self.E_rep.append(gs.E_reported())
        self.t_s.append(t_s)
        self.rows.append(dict(self.pos))

    def robot_xy(self) -> tuple[list[int], np.ndarray]:
        """Every robot heard, and its position at each sample (NaN before it was heard)."""
        ids = sorted({i for r in self.rows for i in r})
        xy = np.full((len(self.rows), len(ids), 2), np.nan)
        for t, r in enumerate(self.rows):
            for j, i in enumerate(ids):
                if i in r:
                    xy[t, j] = r[i]
        return ids, xy


def run_gcs(
    listen: str,
    out_dir: pathlib.Path,
    mission: Mission,
    duration_s: float | None = None,
    sample_hz: int = 10,
    figures: bool = True,
    title: str = "live swarm",
    stop: Callable[[], bool] | None = None,
    signing: SigningConfig | None = None,
    sink: Sink | None = None,
    tlog_zero_time: bool = False,
    resume: bool = False,
) -> dict:
    """Collect until ``duration_s`` has passed (or ``stop()``); write the outputs; return the summary.

    ``sink`` (e.g. :class:`groundstation.mcap.SwarmChannels`) gets every accepted frame and
    sample, robots by their sysid."""
    link = open_link(listen)
    if signing is not None:
        signing = signing.for_link(GCS_LINK_ID)
    gs = GroundStation(mission, out_dir, signing=signing, sink=sink, resume=resume)
    heard = _Heard()
    period_us = 1_000_000 // sample_hz
    t0 = time.monotonic_ns() // 1000
    gs.tlog_epoch_us = 0 if tlog_zero_time else wall_epoch_us(0)  # tlog in Unix-epoch µs, as MAVProxy's
    if signing is not None:  # signing clock: the wall clock at t = 0
        gs.signing = signing.on_wall_clock()
    end = None if duration_s is None else t0 + round(duration_s * 1e6)
    k = 0
    wall0 = time.perf_counter()
    try:
        while not (stop is not None and stop()):
            now = time.monotonic_ns() // 1000
            if end is not None and now >= end:
                break
            got = link.recv_all()
            for data in got:
                heard.hear(gs.receive(time.monotonic_ns() // 1000 - t0, data))
            if now - t0 >= k * period_us:
                heard.sample(gs, k * period_us * 1e-6)
                k += 1
            if got:
                gs.flush()  # a killed station loses at most the record being written
            time.sleep(0.001)
    finally:
        gs.close()
        link.close()
    truth = out_dir / "truth.csv"
    if truth.exists():
        truth.replace(out_dir / "positions.csv")
    ids, robot_xy = heard.robot_xy()
    T = len(heard.rows)
    ts, Et, Er = np.array(heard.t_s), np.array(heard.E_true), np.array(heard.E_rep)
    finite = Et[np.isfinite(Et)]
    summary = {
        "listen": listen, "duration_s": float(ts[-1]) if T else 0.0, "robots": ids,
        "heartbeats": {str(i): heard.heartbeats[i] for i in sorted(heard.heartbeats)},
        "E_from_reported_positions": "E_true column: eq. (10) at the reported positions, intruders unknown",
        "E_first": float(finite[0]) if len(finite) else None, "E_final": float(finite[-1]) if len(finite) else None,
        "E_reported_final": float(Er[-1]) if T else None, "wall_s": time.perf_counter() - wall0,
        "link": gs.link_summary(), "signing": gs.signing_summary(), "tlog_epoch_us": gs.tlog_epoch_us,
        "flight": gs.flight_summary(),
    }  # fmt: skip
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if figures and T and ids:
        _write_figures(out_dir / "figures", mission, title, ts, robot_xy, Et, Er, summary)
    return summary


def _write_figures(d: pathlib.Path, mission: Mission, title: str, ts: np.ndarray, robot_xy: np.ndarray,
                   Et: np.ndarray, Er: np.ndarray, summary: dict) -> None:  # fmt: skip
    """The figures ``swarmcov run`` draws, from what the live station heard."""
    from . import figures as fig

    d.mkdir(parents=True, exist_ok=True)
    snaps = [t for t in (0.0, 0.2, 1.0, 3.0, 6.0, 10.0) if t <= ts[-1]] or [float(ts[-1])]
    if snaps[-1] < ts[-1]:
        snaps.append(float(ts[-1]))
    T = len(ts)
    fig.plot_snapshots(d / "snapshots.png", mission.domain, ts, robot_xy, np.zeros((T, 0, 2)), snaps, title)
    fig.plot_error(d / "coverage_error.png", {"E (reported positions)": (ts, Et), "E_reported": (ts, Er)},
                   None, None, f"{title}: coverage error")  # fmt: skip
    link = summary["link"]
    per = {s: (v["received"], v["lost"]) for s, v in link.items() if s != "all" and v["lost"] is not None}
    fig.plot_link_stats(d / "link_loss.png", per)
    if summary["flight"]:
        fig.plot_flight_states(d / "flight_states.png", summary["flight"], float(ts[-1]), f"{title}: flight states")
