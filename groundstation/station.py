"""The ground station: MAVLink in, tlog and coverage records out.

It hears the swarm only through MAVLink frames (in SITL, through its own link
models) and keeps, per sender, the last reported coverage state and link
statistics from MAVLink sequence numbers. When the simulator also hands it the
truth (robot and intruder positions), it computes the true coverage error
E_true (eq. (10)) with its own geometry (:mod:`groundstation.coverage`), never
the firmware's, so the two check each other.

With a ``signing`` configuration it accepts only frames that pass
:class:`protocol.signing.Verifier` (rejected frames are counted, never logged)
and signs whatever it sends through :meth:`GroundStation.endpoint`.

A ``sink`` (such as :class:`groundstation.mcap.SwarmChannels`, which records
``run.mcap`` and serves Foxglove live) gets every accepted frame and every sample at
the tlog's own timestamps (:meth:`GroundStation.tlog_time_us`), so a recording and its
tlog share one time base.

tlog timestamps are Unix-epoch microseconds, as MAVProxy and QGroundControl write them:
``tlog_epoch_us`` (the Unix time of station time 0) plus station time. Lockstep uses the
fixed :data:`SITL_EPOCH_US`, so one seed still gives a byte-identical tlog; real time the
wall clock at the start; 0 gives the old tlogs counting from zero.
"""

from __future__ import annotations

import csv
import functools
import pathlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from protocol import mavlink_swarmcov as mavlink
from protocol.codec import _EXTRA_TABLE, COVERAGE_COMPID, GCS_SYSID, Frame, FrameReader, endpoint
from protocol.scan import SHIFT as _SHIFT
from protocol.signing import Signer, SigningConfig, Verifier

from . import hear as _hear
from .coverage import ErrorSampler

_COV = mavlink.MAVLINK_MSG_ID_COVERAGE_STATE
FLIGHT_STATES = tuple(
    name.removeprefix("COVERAGE_FLIGHT_STATE_")
    for _, name in sorted((v, k) for k, v in vars(mavlink).items() if k.startswith("COVERAGE_FLIGHT_STATE_")
                          and isinstance(v, int) and k != "COVERAGE_FLIGHT_STATE_ENUM_END")
)  # index = COVERAGE_FLIGHT_STATE value
FLIGHT_COLUMNS = ("t_s", "sysid", "state")
_COMPANION = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
# 2025-01-01 00:00:00 UTC in µs: station time 0 of a lockstep tlog (the signing clock's SITL
# epoch, protocol.signing.SITL_EPOCH, is the same instant).
SITL_EPOCH_US = 1_735_689_600_000_000


def wall_epoch_us(t_us_now: int) -> int:
    """The Unix time (µs) of station time 0, for a station now at ``t_us_now``; a multiple of 4,
    so tlog stamps less the epoch are station time exactly."""
    return (time.time_ns() // 1000 - t_us_now) & ~3

COVERAGE_COLUMNS = ("t_s", "E_true", "E_reported", "robots_reporting")
TRUTH_COLUMNS = ("t_s", "kind", "id", "x_m", "y_m")


@functools.lru_cache(maxsize=8)
def _rows_template(n: int, kind: str) -> str:
    """truth.csv rows of ``n`` positions of ``kind``: ``\0`` for t_s, ``%.6f`` for x and y."""
    return "".join(f"\0,{kind},{i + 1},%.6f,%.6f\n" for i in range(n))


@functools.lru_cache(maxsize=8)
def _truth_template(n_robots: int, n_intruders: int) -> tuple[str, str]:
    """One sample's truth.csv rows (robots, then intruders) split at t_s: its text is
    ``ts.join(parts)`` % (x, y, ...), what csv.writer writes (nothing to quote)."""
    rows = _rows_template(n_robots, "robot") + _rows_template(n_intruders, "intruder")
    return tuple(rows.split("\0"))  # type: ignore[return-value]


def _link_plan(keys: list[int]) -> list[tuple[int, int | None, tuple[int, ...], bool]]:
    """How :meth:`GroundStation.link_summary` reports the sender components ``keys`` (sysid << 8
    | compid, in the order of their rows): per entry, in its order, ``(sysid, compid or None,
    the rows it sums, forwarded)``. A robot's coverage component (the dialect's messages, own
    sequence) counts with the component it belongs to: its companion, or its only other
    component; a component other than the companion of a system that has one is forwarded."""
    row = {k: i for i, k in enumerate(keys)}
    merged: dict[int, list[int]] = {}
    first: dict[int, int] = {}  # sysid -> its first key in merged
    for key in sorted(row, key=lambda k: (k >> 8, k & 0xFF == COVERAGE_COMPID, k & 0xFF)):
        sysid, compid = key >> 8, key & 0xFF
        if compid == COVERAGE_COMPID:
            host = sysid << 8 | _COMPANION
            host = host if host in merged else first.get(sysid)
            if host is not None:
                merged[host].append(row[key])
                continue
        merged[key] = [row[key]]
        first.setdefault(sysid, key)
    comps: dict[int, int] = {}
    for key in merged:
        comps[key >> 8] = comps.get(key >> 8, 0) + 1
    plan = []
    for key in sorted(merged):
        sysid, compid = key >> 8, key & 0xFF
        forwarded = compid != _COMPANION and (sysid << 8 | _COMPANION) in row
        plan.append((sysid, None if comps[sysid] == 1 else compid, tuple(merged[key]), forwarded))
    return plan


@dataclass
class SenderStats:
    """Frames heard from one MAVLink system, and those its sequence numbers say were lost.

    A gap in the 8-bit sequence counts the skipped numbers as lost; a frame that
    arrives late (at most 127 behind the newest) and fills such a gap takes its
    loss back and counts as reordered, so jitter and reordering are not loss.
    """

    received: int = 0
    lost: int = 0
    duplicates: int = 0
    reordered: int = 0
    last_seq: int = -1
    missing: set[int] = field(default_factory=set)

    def update(self, seq: int) -> None:
        self.received += 1
        last = self.last_seq
        if last < 0:
            self.last_seq = seq
            return
        gap = (seq - last) & 0xFF
        if gap == 0:
            self.duplicates += 1
        elif gap < 128:
            missing = self.missing
            for k in range(1, gap + 1):
                missing.discard((last + k) & 0xFF)  # numbers reused since they went missing
            for k in range(1, gap):
                missing.add((last + k) & 0xFF)
            self.lost += gap - 1
            self.last_seq = seq
        elif seq in self.missing:  # late: it was counted lost
            self.missing.discard(seq)
            self.lost -= 1
            self.reordered += 1
        else:
            self.duplicates += 1  # late and already seen


@dataclass
class Mission:
    """What the ground station knows of the task: Q and the density of eq. (47)."""

    domain: np.ndarray
    amp: float = 0.64
    sigma: float = 0.5
    base: float = 1.0


@dataclass
class Sample:
    t_s: float
    E_true: float
    E_reported: float
    robots_reporting: int


def _E_bound(m: Mission, max_intruders: int = 16) -> float:
    """An upper bound on any robot's E_i (eq. (9)) in Q: phi at most base + A per intruder, over
    the whole of Q, times the squared diameter of Q. A report above it is not a cell of Q."""
    q = np.asarray(m.domain, dtype=float)
    x, y = q[:, 0], q[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1))))
    diam2 = float(max(((q[:, None, :] - q[None, :, :]) ** 2).sum(-1).max(), 0.0))
    return (m.base + m.amp * max_intruders) * area * diam2


class Sink(Protocol):
    """Where a :class:`GroundStation` also sends what it hears and samples (times: tlog µs)."""

    # Optional: ``wanted``, the message ids whose frames it looks at (absent or None: all).

    def frames(self, t_us: int, frames: list[Frame]) -> None: ...

    def sample(self, station: GroundStation, t_us: int, s: Sample, robots: np.ndarray,
               intruders: np.ndarray, robot_ids: list[int]) -> None: ...  # fmt: skip

    def close(self) -> None: ...


def repair_tlog(path: pathlib.Path) -> tuple[int, int]:
    """Cut ``path`` back to its last whole record (8-byte timestamp, then one MAVLink 1 or 2
    frame of the length its header gives); returns (records kept, bytes cut). A station
    killed mid-write leaves at most one partial record; what follows a damaged record
    cannot be framed and is cut too."""
    data = path.read_bytes()
    i, n, records = 0, len(data), 0
    while i + 8 < n:
        stx = data[i + 8]
        if stx == 0xFD and i + 11 <= n:
            flen = 12 + data[i + 9] + (13 if data[i + 10] & 1 else 0)
        elif stx == 0xFE and i + 10 <= n:
            flen = 8 + data[i + 9]
        else:
            break
        if i + 8 + flen > n:
            break
        i += 8 + flen
        records += 1
    if i < n:
        with open(path, "r+b") as f:
            f.truncate(i)
    return records, n - i


@dataclass
class GroundStation:
    """Collects telemetry; optionally records a tlog, coverage.csv and truth.csv in ``out_dir``."""

    mission: Mission
    out_dir: pathlib.Path | None = None
    reader: FrameReader = field(default_factory=lambda: FrameReader(wanted=(_COV,)))
    samples: list[Sample] = field(default_factory=list)
    signing: SigningConfig | None = None
    sink: Sink | None = None  # closed with the station
    tlog_epoch_us: int = SITL_EPOCH_US  # Unix time (µs) of station time 0; 0: tlog from zero
    # Write on after an earlier station's files in out_dir (a restart): the tlog is cut back
    # to its last whole record, then appended to; the CSVs are appended to.
    resume: bool = False

    def __post_init__(self) -> None:
        self.flight_state: dict[int, int] = {}  # sysid -> last COVERAGE_STATE.flight_state
        self.flight_log: list[tuple[float, int, str]] = []  # (t_s, sysid, state) at every change
        self._flight = self._flight_w = None
        self.verifier: Verifier | None = None
        self._signers: list[Signer] = []
        if self.signing is not None:
            self.verifier = self.signing.verifier()
            self.reader = FrameReader(wanted=(_COV,), verifier=self.verifier, datagram=True)
        self.reader.datagram = True  # each receive() is whole datagrams (UDP, or a lockstep tick's)
        # Per sender component and per robot, in arrays the compiled receive updates (stats,
        # reported_E and rejected_reports read them).
        self._hs = _hear.HearState()
        self._link_plan: tuple | None = None  # link_counts: its plan, by the keys heard
        self._no_damage = np.zeros_like(self.reader._counts)  # receive() re-walks valid frames
        self._E_max = _E_bound(self.mission)
        # Load the compiled geometry now, so the first sample costs what every sample costs.
        m = self.mission
        self._E_true = ErrorSampler(m.domain, m.amp, m.sigma, m.base)
        self._E_true.E(np.zeros((1, 2)), np.zeros((1, 2)))
        self._tlog = self._cov = self._truth = None
        self._cov_w = self._truth_w = None
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            tlog = self.out_dir / "telemetry.tlog"
            self.resumed_records = repair_tlog(tlog)[0] if self.resume and tlog.exists() else 0
            mode = "a" if self.resume else "w"
            new = {n: not self.resume or not (self.out_dir / n).exists() or (self.out_dir / n).stat().st_size == 0
                   for n in ("coverage.csv", "truth.csv")}  # fmt: skip
            self._tlog = open(tlog, mode + "b")
            self._cov = open(self.out_dir / "coverage.csv", mode, newline="")
            self._truth = open(self.out_dir / "truth.csv", mode, newline="")
            self._cov_w = csv.writer(self._cov, lineterminator="\n")
            self._truth_w = csv.writer(self._truth, lineterminator="\n")
            if new["coverage.csv"]:
                self._cov_w.writerow(COVERAGE_COLUMNS)
            if new["truth.csv"]:
                self._truth_w.writerow(TRUTH_COLUMNS)

    # ------------------------------------------------------------ MAVLink in
    def tlog_time_us(self, t_us: int) -> int:
        """The tlog timestamp of station time ``t_us``: Unix-epoch µs (``tlog_epoch_us`` +
        ``t_us``), the low 2 bits cleared, since pymavlink's reader takes them as a link number."""
        return (self.tlog_epoch_us + t_us) & ~3

    def receive(self, t_us: int, data: bytes) -> list[Frame]:
        """Bytes heard on the ground station's link at simulated time ``t_us``; returns the
        frames it accepted (CRC-valid and, when signed, verified)."""
        now = None
        if self.signing is not None:
            now = self.signing.timestamp(t_us)
            for s in self._signers:
                s.at(t_us)
        frames = self.reader.feed(data, now)
        if not frames:
            return frames
        # The accepted frames, joined, walk the compiled receive again: all of them are found
        # (each is valid, so the walk steps from one to the next) and counted as hear() counts.
        joined = frames[0][5] if len(frames) == 1 else b"".join([fr[5] for fr in frames])
        self._account(t_us, joined, self._no_damage)
        if self.sink is not None:
            self.sink.frames(self.tlog_time_us(t_us), frames)
        return frames

    def hear(self, t_us: int, data: bytes) -> int:
        """:meth:`receive` without the frames: the same tlog, counts, reports and sink, in one
        compiled pass when there is no verifier and no stream remainder; returns the number of
        frames accepted. A sink gets the frames of the ids it wants (its ``wanted``, when it
        has one), as :meth:`receive` would give them."""
        if not self.hears_compiled:
            return len(self.receive(t_us, data))
        found = self._account(t_us, data, self.reader._counts)
        self.heard(t_us, data, found)
        return found

    @property
    def hears_compiled(self) -> bool:
        """Whether :meth:`hear` takes a datagram in its compiled pass: no signature verifier
        and no stream remainder (a datagram reader)."""
        reader = self.reader
        return reader.verifier is None and not reader._buf and reader.datagram

    def heard(self, t_us: int, data: bytes | Callable[[], bytes], found: int) -> None:
        """What :meth:`hear` does after its compiled pass found ``found`` frames in ``data``
        (or in what ``data()`` returns, asked for only when a sink wants frames): the reader's
        count and the sink's frames."""
        self.reader.frames_ok += found
        if found and self.sink is not None:
            if callable(data):
                data = data()
            frames = self._frames(data, found, getattr(self.sink, "wanted", None))
            if frames:
                self.sink.frames(self.tlog_time_us(t_us), frames)

    def _frames(self, data: bytes, found: int, wanted) -> list[Frame]:
        """The frames :meth:`_account` just found in ``data`` (its rows), those of ``wanted``
        ids only (None: all), each as :meth:`protocol.codec.FrameReader.feed` returns it."""
        frame_of = self.reader.frame_of  # as FrameReader.feed makes them
        frames: list[Frame] = []
        for start, flen, msgid in self._hs.rows[:found].tolist():
            if wanted is None or msgid in wanted:
                frames.append(frame_of(data[start : start + flen], msgid))
        return frames

    def _account(self, t_us: int, data: bytes, counts: np.ndarray) -> int:
        """The compiled receive (:func:`groundstation.hear.hear`) over the datagram ``data``:
        tlog records, per-sender counts, coverage reports and flight-state changes."""
        n = len(data)
        if n == 0:
            return 0
        hs = self._hs
        if n > hs.max_n:
            hs.reserve(n)
        found, w, n_ev, senders = _hear.hear(
            np.frombuffer(data, dtype=np.uint8), _EXTRA_TABLE, hs.rows, counts, hs.pre, _SHIFT,
            (self.tlog_epoch_us + t_us) & ~3, hs.slot, hs.st, hs.miss, hs.cov, hs.ctl, hs.events,
            hs.tlog, hs.u4, self._E_max)  # fmt: skip
        self.accounted(t_us, w, n_ev, senders)
        return found

    @property
    def hear_state(self) -> tuple[_hear.HearState, np.ndarray, float]:
        """What the compiled pass (:func:`groundstation.hear.hear`) of :meth:`hear` works on:
        its state and scratch, the reader's per-message counts and the bound on a report's
        error, for a caller that runs the pass itself (on a datagram of at most
        ``HearState.max_n`` bytes), then :meth:`accounted` and :meth:`heard`."""
        return self._hs, self.reader._counts, self._E_max

    def accounted(self, t_us: int, w: int, n_ev: int, senders: int,
                  tlog: memoryview | None = None) -> None:  # fmt: skip
        """After a compiled pass at ``t_us`` (:meth:`hear_state`) that wrote ``w`` tlog bytes
        (into the state's scratch, or ``tlog``: a caller's buffer of several passes' records),
        found ``n_ev`` flight-state changes and left ``senders`` senders: room for the next
        datagram's new senders, the tlog records, the changes."""
        hs = self._hs
        if senders != hs.senders:  # new senders: fewer free rows for the next datagram
            hs.reserve(0)
        if w and self._tlog is not None:
            # tlog records: 8-byte big-endian microseconds (tlog_time_us), then the raw frame.
            self._tlog.write((hs.tlog_view if tlog is None else tlog)[:w])
        if n_ev:
            for sysid, state in hs.events[:n_ev].tolist():
                self._flight_change(t_us, sysid, state)

    @property
    def stats(self) -> dict[tuple[int, int], SenderStats]:
        """Per sender component (sysid, compid), in the order first heard (a companion, 191, and
        its autopilot, 1, forwarded, number their frames independently). A copy."""
        hs = self._hs
        n = int(hs.ctl[_hear.CTL_SENDERS])
        out: dict[tuple[int, int], SenderStats] = {}
        for row, miss in zip(hs.st[:n].tolist(), hs.miss[:n]):
            key = row[_hear.KEY]
            out[key >> 8, key & 0xFF] = SenderStats(
                received=row[_hear.RECEIVED], lost=row[_hear.LOST],
                duplicates=row[_hear.DUPLICATES],
                reordered=row[_hear.REORDERED], last_seq=row[_hear.LAST_SEQ],
                missing=set(np.flatnonzero(miss).tolist()))  # fmt: skip
        return out

    @property
    def reported_E(self) -> dict[int, float]:
        """sysid -> the E_i of its last accepted COVERAGE_STATE, for the robots whose report
        holds (valid, in range), by sysid. A copy."""
        cov = self._hs.cov
        ids = np.flatnonzero(cov[:, 1])
        return dict(zip(ids.tolist(), cov[ids, 0].tolist()))

    @property
    def rejected_reports(self) -> int:
        """COVERAGE_STATE frames with a negative, absurd or non-robot E_i."""
        return int(self._hs.ctl[_hear.CTL_REJECTED])

    def endpoint(self, out, compid: int = mavlink.MAV_COMP_ID_MISSIONPLANNER) -> mavlink.MAVLink:
        """A sender as system 255, signed with this station's configuration when it has one.

        Its signing clock follows the times given to :meth:`receive`."""
        mav = endpoint(GCS_SYSID, compid, out)
        if self.signing is not None:
            self._signers.append(self.signing.attach(mav))
        return mav

    def signing_summary(self) -> dict[str, int] | None:
        """The verifier's counters (accepted, unsigned, bad_signature, replayed, ...), or None unsigned."""
        return None if self.verifier is None else self.verifier.counters()

    def E_reported(self) -> float:
        """Sum of the robots' last reported E_i (what the swarm believes)."""
        return float(sum(self.reported_E.values()))  # eq. (10), in sysid order

    # ------------------------------------------------------------- truth in
    def sample(self, t_s: float, robots: np.ndarray, intruders: np.ndarray,
               robot_ids: list[int] | None = None) -> Sample:  # fmt: skip
        """Record one sample: E_true from true positions (eq. (10)) next to E_reported.

        ``robot_ids``: the sysid of each row of ``robots`` (default 1..N)."""
        E = self._E_true.E(robots, intruders.reshape(-1, 2))  # coverage_error(...).E
        E_rep, n_rep = _hear.reported_sum(self._hs.cov)  # E_reported(), len(reported_E)
        s = Sample(t_s, E, E_rep, n_rep)
        self.samples.append(s)
        if self._cov is not None:
            ts = f"{t_s:.3f}"
            # The rows csv.writer would write (nothing to quote), each file's in one call.
            self._cov.write(f"{ts},{E:.9g},{E_rep:.9g},{n_rep}\n")
            xy = np.asarray(robots, dtype=float).ravel().tolist()
            xy += np.asarray(intruders, dtype=float).ravel().tolist()
            self._truth.write(ts.join(_truth_template(len(robots), len(intruders))) % tuple(xy))
        if self.sink is not None:
            ids = list(range(1, len(robots) + 1)) if robot_ids is None else list(robot_ids)
            self.sink.sample(self, self.tlog_time_us(round(t_s * 1e6)), s, robots, intruders, ids)
        return s

    def link_summary(self) -> dict[str, dict[str, float]]:
        """Per-sender received/lost/duplicate counts and loss fraction, plus the total.

        A sender is a component; a system heard with several (a companion, 191, and the
        autopilot it forwards, 1) is listed per component, "3:191" and "3:1". A companion
        forwards only its autopilot's status, not every frame the autopilot numbers, so the
        gaps in the autopilot's sequence are not loss: its entry has ``lost`` and ``loss``
        None (not measurable) and stays out of the total."""
        out: dict[str, dict[str, float]] = {}
        senders, total = self.link_counts()
        for sysid, compid, received, n_lost, duplicates, reordered, forwarded in senders:
            name = str(sysid) if compid is None else f"{sysid}:{compid}"  # "3", or "3:191", "3:1"
            if forwarded:
                out[name] = {"received": received, "lost": None, "duplicates": duplicates,
                             "reordered": None, "loss": None, "forwarded": True}  # fmt: skip
                continue
            n = received + n_lost
            out[name] = {"received": received, "lost": n_lost, "duplicates": duplicates,
                         "reordered": reordered, "loss": n_lost / n if n else 0.0}  # fmt: skip
        rx, lost = total
        out["all"] = {"received": rx, "lost": lost, "loss": lost / (rx + lost) if rx + lost else 0.0,
                      "crc_bad": self.reader.frames_bad, "unknown": self.reader.unknown,
                      "rejected_reports": self.rejected_reports}  # fmt: skip
        return out

    def link_counts(self) -> tuple[list[tuple[int, int | None, int, int, int, int, bool]],
                                   tuple[int, int]]:  # fmt: skip
        """What :meth:`link_summary` says, as numbers: per sender, in its order, ``(sysid,
        compid, received, lost, duplicates, reordered, forwarded)`` (``compid`` None when the
        sender is the system's only entry, named by its sysid alone), and the total
        ``(received, lost)`` over the senders that are not forwarded."""
        hs = self._hs
        n = int(hs.ctl[_hear.CTL_SENDERS])
        keys = hs.st[:n, _hear.KEY]
        plan = self._link_plan
        if plan is None or plan[0] != keys.tobytes():
            entries = _link_plan(keys.tolist())
            sums = np.zeros((len(entries), n), dtype=np.int64)  # entry -> the rows it sums
            for e, (_, _, at, _) in enumerate(entries):
                sums[e, list(at)] = 1
            kept = np.array([not fwd for *_, fwd in entries], dtype=np.int64)
            plan = self._link_plan = (keys.tobytes(), entries, sums, kept)
        _, entries, sums, kept = plan
        # [received, lost, duplicates, reordered] per entry: its rows of HearState.st summed
        counts = sums @ hs.st[:n, :4]
        rx, lost = (kept @ counts[:, :2]).tolist() if n else (0, 0)
        out = [(sysid, compid, *c, forwarded)
               for (sysid, compid, _, forwarded), c in zip(entries, counts.tolist())]  # fmt: skip
        return out, (rx, lost)

    def _flight_change(self, t_us: int, sysid: int, state: int) -> None:
        """A robot's flight manager changed state: logged, and in ``flight.csv`` (written only
        for robots that have a flight manager, i.e. next to an autopilot)."""
        self.flight_state[sysid] = state
        name = FLIGHT_STATES[state] if 0 <= state < len(FLIGHT_STATES) else str(state)
        row = (round(t_us * 1e-6, 3), sysid, name)
        self.flight_log.append(row)
        if self.out_dir is not None:
            if self._flight is None:
                self._flight = open(self.out_dir / "flight.csv", "w", newline="")
                self._flight_w = csv.writer(self._flight, lineterminator="\n")
                self._flight_w.writerow(FLIGHT_COLUMNS)
            self._flight_w.writerow((f"{row[0]:.3f}", sysid, name))

    def flight_summary(self) -> dict[str, dict] | None:
        """Per robot: its last flight state and every change (t_s, state); None without any."""
        if not self.flight_log:
            return None
        out: dict[str, dict] = {}
        for t, sysid, name in self.flight_log:
            d = out.setdefault(str(sysid), {"final": name, "transitions": []})
            d["final"] = name
            d["transitions"].append([t, name])
        return {k: out[k] for k in sorted(out, key=int)}

    def flush(self) -> None:
        """Push what is recorded to the files (a real-time station does after each batch, so a
        killed station loses at most the record being written, which a restart cuts away)."""
        for f in (self._tlog, self._cov, self._truth):
            if f is not None:
                f.flush()

    def close(self) -> None:
        sink, self.sink = self.sink, None
        if sink is not None:
            sink.close()
        for f in (self._tlog, self._cov, self._truth, self._flight):
            if f is not None:
                f.close()
        self._tlog = self._cov = self._truth = self._flight = None
        self._cov_w = self._truth_w = None
