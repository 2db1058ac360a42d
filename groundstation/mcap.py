"""What the ground station sees, as Foxglove channels: recorded to ``run.mcap``, served live.

:class:`SwarmChannels` is a sink of :class:`~groundstation.station.GroundStation`: it
gets every accepted frame and every sample, at the tlog's own timestamps, and logs
them on a set of channels of the Foxglove SDK (one :class:`foxglove.Context` per run,
so an MCAP writer and a live WebSocket server see exactly the same messages):

========================  =============================  ==============================
topic                     schema                          when
========================  =============================  ==============================
``/scene``                ``foxglove.SceneUpdate``        every sample: Q, each robot
                                                          (sphere, label, Voronoi cell
                                                          from this package's own
                                                          geometry, trail), intruders
``/coverage/error``       ``swarmcov.CoverageError``      every sample: ``E_true``,
                          (JSON)                          ``E_reported``, robots reporting
``/link/stats``           ``swarmcov.LinkStats`` (JSON)   every sample: per sender and
                                                          all, from sequence numbers
``/robot/coverage_state`` ``swarmcov.COVERAGE_STATE``     every COVERAGE_STATE heard: all
                          (JSON)                          its fields, plus ``sysid``
``/robot/coverage_timing`` ``swarmcov.COVERAGE_TIMING``   every COVERAGE_TIMING heard
``/robot/heartbeat``      ``swarmcov.HEARTBEAT`` (JSON)   every HEARTBEAT heard (the
                                                          robot's mode and state)
``/events``               ``foxglove.Log``                robots first heard; events a
                                                          runner reports (:meth:`event`)
========================  =============================  ==============================

The robot channels carry every field of the dialect's message, schema included, so a
field added to COVERAGE_STATE (a flight state, a fault flag) is recorded without a
change here. Timestamps: each message's log time is the tlog timestamp of the frame
(or of the sample instant) in nanoseconds; scene entities carry the same time.
Non-finite numbers (a centroid of an invalid cell) are written as JSON ``null``.

The Foxglove SDK (``foxglove-sdk`` on PyPI, import name ``foxglove``) is optional:
:func:`foxglove_missing` says how to get it.
"""

from __future__ import annotations

import json
import math
import operator
import pathlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from protocol import mavlink_swarmcov as mavlink
from protocol.codec import Frame

if TYPE_CHECKING:  # pragma: no cover
    from .station import GroundStation, Sample

INSTALL_HINT = "pip install 'swarmcov[viz]' (or: pip install foxglove-sdk)"
FRAME_ID = "map"  # the coverage plane: x east, y north, z up
TRAIL_S = 10.0  # seconds of trail drawn behind each robot and intruder

TOPIC_SCENE = "/scene"
TOPIC_ERROR = "/coverage/error"
TOPIC_LINK = "/link/stats"
TOPIC_EVENTS = "/events"
TOPIC_FAULTS = "/faults"
#: Robot messages recorded with all their fields: id -> topic.
ROBOT_TOPICS = {
    mavlink.MAVLINK_MSG_ID_COVERAGE_STATE: "/robot/coverage_state",
    mavlink.MAVLINK_MSG_ID_COVERAGE_TIMING: "/robot/coverage_timing",
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: "/robot/heartbeat",
}
_MAX_SYSID = 250  # robots; ground stations (255, ...) are not drawn
_COV = mavlink.MAVLINK_MSG_ID_COVERAGE_STATE


def _enum_name(enum: str, value: int, prefix: str) -> str:
    """The dialect's name of ``value`` in ``enum`` without its prefix (the number if unknown)."""
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name.removeprefix(prefix) if entry is not None else str(value)

ROBOT_RGBA = (0.12, 0.47, 0.71, 1.0)  # figures.ROBOT_COLOUR (tab:blue)
INTRUDER_RGBA = (0.84, 0.15, 0.16, 1.0)  # figures.INTRUDER_COLOUR (tab:red)
CELL_RGBA = (0.6, 0.6, 0.6, 1.0)
DOMAIN_RGBA = (0.85, 0.85, 0.85, 1.0)

_ERROR_SCHEMA = {
    "title": "swarmcov.CoverageError",
    "type": "object",
    "description": "Coverage error at one ground-station sample (eq. (10)).",
    "properties": {
        "t_s": {"type": "number", "description": "sample time, s since the run started"},
        "E_true": {"type": ["number", "null"],
                   "description": "E from true positions (swarmcov gcs: from reported positions)"},
        "E_reported": {"type": "number", "description": "sum of the robots' reported E_i"},
        "robots_reporting": {"type": "integer"},
    },
}  # fmt: skip
_SENDER = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in
                   ("sysid", "received", "lost", "duplicates", "reordered", "loss")},
}  # fmt: skip
_FAULTS_SCHEMA = {
    "title": "swarmcov.Faults",
    "type": "object",
    "description": "Faults the simulator applies that are active at one sample.",
    "properties": {
        "t_s": {"type": "number"},
        "n_active": {"type": "integer"},
        "active": {"type": "array", "items": {"type": "object", "properties": {
            "spec": {"type": "string"}, "kind": {"type": "string"},
            "sysid": {"type": ["integer", "null"]}}}},
    },
}  # fmt: skip
FAULT_RGBA = (0.55, 0.55, 0.55, 1.0)  # a robot under a fault is drawn grey
_LINK_SCHEMA = {
    "title": "swarmcov.LinkStats",
    "type": "object",
    "description": "Frames heard and lost per sender, from MAVLink sequence numbers.",
    "properties": {
        "t_s": {"type": "number"},
        "senders": {"type": "array", "items": _SENDER},
        "all": {"type": "object", "properties": {k: {"type": "number"} for k in
                ("received", "lost", "loss", "crc_bad", "unknown")}},
    },
}  # fmt: skip


class VizError(ValueError):
    """A visualisation option that cannot be honoured (bad input: one line, exit status 2)."""


def foxglove_missing() -> str | None:
    """None when the Foxglove SDK imports; else the one line that says how to get it."""
    try:
        import foxglove
        import foxglove.messages  # noqa: F401
    except ImportError:
        return f"the Foxglove SDK is not installed: {INSTALL_HINT}"
    return None


def message_schema(msg_class: type) -> dict[str, Any]:
    """JSON schema of a dialect message: every field with its MAVLink type and unit."""
    units = getattr(msg_class, "fieldunits_by_name", {}) or {}
    props: dict[str, Any] = {"sysid": {"type": "integer"}, "compid": {"type": "integer"}}
    for name, typ in zip(msg_class.fieldnames, msg_class.fieldtypes):
        number = "number" if typ in ("float", "double") else "integer"
        p: dict[str, Any] = {"type": [number, "null"] if number == "number" else number,
                             "description": typ + (f", {units[name]}" if name in units else "")}  # fmt: skip
        props[name] = p
    for name, enum in _named_enums(msg_class).items():
        props[f"{name}_name"] = {"type": "string", "description": f"{name} as its {enum} name"}
    return {"title": f"swarmcov.{msg_class.msgname}", "type": "object", "properties": props}


def _named_enums(msg_class: type) -> dict[str, str]:
    """Fields of ``msg_class`` whose values are entries of an enum (not bitmasks): name -> enum."""
    shown = getattr(msg_class, "fielddisplays_by_name", {}) or {}
    return {f: e for f, e in (getattr(msg_class, "fieldenums_by_name", {}) or {}).items()
            if shown.get(f) != "bitmask"}  # fmt: skip


def _log_of(channel: Any) -> Callable[[bytes, int], None]:
    """``channel.log(data, log_time=t)`` for bytes ``data``, as ``log(data, t)``: the SDK's
    ``BaseChannel.log`` (what ``Channel.log`` calls for bytes) where there is one."""
    base = getattr(channel, "base", None)
    if base is not None and callable(getattr(base, "log", None)):
        return base.log
    return lambda data, t: channel.log(data, log_time=t)


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


def _error_json(s: Sample, exact: bool) -> bytes:
    """``/coverage/error`` of sample ``s``: json.dumps of its dict (in one %-format when every
    number is a finite float or an int, as %r and %d write them as json.dumps does)."""
    e, rep, n = s.E_true, s.E_reported, s.robots_reporting
    if exact and type(e) is float and type(rep) is float and type(n) is int and math.isfinite(rep):
        if math.isfinite(e):
            return b'{"t_s": %r, "E_true": %r, "E_reported": %r, "robots_reporting": %d}' % (
                s.t_s, e, rep, n)
        return b'{"t_s": %r, "E_true": null, "E_reported": %r, "robots_reporting": %d}' % (
            s.t_s, rep, n)
    err = {"t_s": s.t_s, "E_true": _finite(s.E_true), "E_reported": rep, "robots_reporting": n}
    return json.dumps(err).encode()


_SENDER_JSON = {  # a /link/stats sender: (with a compid, forwarded) -> its %-format
    (False, False): b'{"sysid": %d, "received": %d, "lost": %d, "duplicates": %d, '
                    b'"reordered": %d, "loss": %r}',
    (True, False): b'{"sysid": %d, "compid": %d, "received": %d, "lost": %d, "duplicates": %d, '
                   b'"reordered": %d, "loss": %r}',
    (False, True): b'{"sysid": %d, "received": %d, "lost": null, "duplicates": %d, '
                   b'"reordered": null, "loss": null, "forwarded": true}',
    (True, True): b'{"sysid": %d, "compid": %d, "received": %d, "lost": null, "duplicates": %d, '
                  b'"reordered": null, "loss": null, "forwarded": true}',
}  # fmt: skip
_LINK_JSON = (b'{"t_s": %r, "senders": [%s], "all": {"received": %d, "lost": %d, "loss": %r, '
              b'"crc_bad": %d, "unknown": %d, "rejected_reports": %d}}')  # fmt: skip


def _link_json(station: GroundStation, t_s: float, exact: bool) -> bytes:
    """``/link/stats``: json.dumps of the station's link summary with each sender's sysid (and
    compid, when it is listed per component) in front, written from
    :meth:`~groundstation.station.GroundStation.link_counts` (``exact``: ``t_s`` is a finite
    float)."""
    senders, (rx, lost) = station.link_counts()
    bad, unknown = station.reader.frames_bad, station.reader.unknown
    if not (exact and type(bad) is int and type(unknown) is int):
        link = station.link_summary()
        out = [{"sysid": int(k.split(":")[0]),
                **({"compid": int(k.split(":")[1])} if ":" in k else {}), **v}
               for k, v in link.items() if k != "all"]  # "3", or "3:191" / "3:1"  # fmt: skip
        return json.dumps({"t_s": t_s, "senders": out, "all": link["all"]}).encode()
    parts = []
    for sysid, compid, received, n_lost, duplicates, reordered, forwarded in senders:
        head = (sysid,) if compid is None else (sysid, compid)
        fmt = _SENDER_JSON[compid is not None, forwarded]
        if forwarded:
            parts.append(fmt % (*head, received, duplicates))
        else:
            n = received + n_lost
            parts.append(fmt % (*head, received, n_lost, duplicates, reordered,
                                n_lost / n if n else 0.0))  # fmt: skip
    loss = lost / (rx + lost) if rx + lost else 0.0
    return _LINK_JSON % (t_s, b", ".join(parts), rx, lost, loss, bad, unknown,
                         station.rejected_reports)  # fmt: skip


# A robot's metadata from its error on: the pairs before it, then KeyValuePair(key, value) (tag
# 6) of error and of mass with one-byte lengths (0x32, its size, the key field: 0x0a, 5 or 4,
# the key; the value field: 0x12, its size, the value), then the pairs after them.
_LABEL_META = b"%s2%c\x0a\x05error\x12%c%s2%c\x0a\x04mass\x12%c%s%s"


class _Decoder:
    """Payload of one message id as a dict of named fields (from the codec's wire tuple), and
    as the JSON text of that dict (:meth:`encode`)."""

    def __init__(self, msg_class: type) -> None:
        self.names = list(msg_class.ordered_fieldnames)
        self.floats = {n for n, t in zip(msg_class.fieldnames, msg_class.fieldtypes)
                       if t in ("float", "double")}  # fmt: skip
        self._unpack = msg_class.unpacker.unpack_from
        self._size = msg_class.unpacker.size
        self.enums = [(f, e, e + "_") for f, e in _named_enums(msg_class).items()]
        self.index = {n: i for i, n in enumerate(self.names)}  # field -> place in the wire tuple
        # encode(): the text json.dumps writes for fields(), as one %-format of the wire tuple
        # (keys in the same order, %d for integers, %r for floats as float.__repr__, the
        # enums' names JSON-encoded once). Messages with arrays or strings take the dict.
        arrays = any(getattr(msg_class, "array_lengths", ()))
        scalar = not arrays and "char" not in msg_class.fieldtypes
        # (bytes: %r of a float is its ascii(), float.__repr__; %s takes the names' bytes)
        self._template: bytes | None = None
        if scalar:
            keys = ["sysid", "compid", *self.names]
            spec = ["%d", "%d", *("%r" if n in self.floats else "%d" for n in self.names)]
            keys += [f"{name}_name" for name, _, _ in self.enums]
            spec += ["%s"] * len(self.enums)
            self._template = ("{" + ", ".join(f"{json.dumps(k).replace('%', '%%')}: {v}"
                                              for k, v in zip(keys, spec)) + "}").encode()  # fmt: skip
        at = [self.index[n] for n in self.names if n in self.floats]
        # the float fields of a wire tuple as a tuple (the first twice: one alone gives a value)
        self._floats_of = operator.itemgetter(*at, *at[:1]) if at else None
        # the enum fields' values, and their JSON-encoded names by those values
        at = [self.index[name] for name, _, _ in self.enums]
        self._enums_of = operator.itemgetter(*at, *at[:1]) if at else None
        self._names_by: dict[tuple, tuple[bytes, ...]] = {}
        self._enum_json = [(self.index[name], {v: json.dumps(entry.name.removeprefix(prefix))
                                               for v, entry in mavlink.enums.get(enum, {}).items()})
                           for name, enum, prefix in self.enums]  # fmt: skip
        # field -> (its place in the wire tuple, value -> name): the names fields() gives
        self._names = {
            name: (self.index[name], {v: entry.name.removeprefix(prefix)
                                      for v, entry in mavlink.enums.get(enum, {}).items()})
            for name, enum, prefix in self.enums
        }  # fmt: skip

    def name_of(self, field: str, vals: tuple) -> str:
        """The name of enum field ``field`` in the wire tuple ``vals``, as ``fields()`` gives
        ``<field>_name`` (the number when the enum has no such entry)."""
        at, names = self._names[field]
        v = vals[at]
        name = names.get(v)
        return str(v) if name is None else name

    def values(self, fr: Frame) -> tuple:
        """The wire tuple of ``fr``'s payload (a trimmed payload padded with zeros)."""
        vals = fr.fields
        if vals is None:  # not unpacked by the station's reader
            raw = fr.raw
            plen = raw[1]
            if plen >= self._size:
                return self._unpack(raw, 10)
            vals = self._unpack(raw[10 : 10 + plen] + bytes(self._size - plen))
        return vals

    def fields(self, fr: Frame, vals: tuple | None = None) -> dict[str, Any]:
        """The payload of ``fr`` as named fields (``vals``: its wire tuple, if unpacked), with
        ``sysid``, ``compid`` and each enum field's name; NaN and infinities as None."""
        return self._fields(fr.sysid, fr.compid, self.values(fr) if vals is None else vals)

    def _fields(self, sysid: int, compid: int, vals: tuple) -> dict[str, Any]:
        out: dict[str, Any] = {"sysid": sysid, "compid": compid}
        for name, v in zip(self.names, vals):
            if isinstance(v, bytes):  # char arrays
                v = v.rstrip(b"\0").decode("ascii", "replace")
            elif name in self.floats:
                v = _finite(float(v))
            out[name] = v
        for name, enum, prefix in self.enums:  # e.g. flight_state_name = "COVER": plottable as a state
            out[f"{name}_name"] = _enum_name(enum, out[name], prefix)
        return out

    def encode(self, fr: Frame, vals: tuple) -> bytes:
        """``json.dumps(self.fields(fr, vals)).encode()``, the same bytes."""
        return self.text(fr.sysid, fr.compid, vals)

    def text(self, sysid: int, compid: int, vals: tuple) -> bytes:
        """:meth:`encode` of a frame from ``sysid``, ``compid`` with the wire tuple ``vals``."""
        tmpl = self._template
        if tmpl is not None:
            floats = self._floats_of
            # sum: NaN or infinite when any float is; those are written as null by fields()
            if floats is None or math.isfinite(sum(floats(vals))):
                if self._enums_of is None:
                    return tmpl % (sysid, compid, *vals)
                key = self._enums_of(vals)
                names = self._names_by.get(key)
                if names is None:
                    if len(self._names_by) > 4096:  # a few sets of values in a run; never unbounded
                        self._names_by.clear()
                    names = self._names_by[key] = tuple(
                        (m.get(vals[i]) or json.dumps(str(vals[i]))).encode() for i, m in self._enum_json)
                return tmpl % (sysid, compid, *vals, *names)
        return json.dumps(self._fields(sysid, compid, vals)).encode()


class SwarmChannels:
    """The run's Foxglove channels, fed by a :class:`GroundStation` (its ``sink``).

    ``domain`` is Q (CCW, m). Sinks attach to :attr:`context`: :func:`open_recording`
    (MCAP) and :func:`groundstation.foxglove_live.start_live` (WebSocket). ``pacer``
    (optional) is called with each sample's time in seconds before it is logged, so a
    lockstep run can be streamed at the pace of the wall clock.
    """

    def __init__(self, domain: np.ndarray, trail_s: float = TRAIL_S) -> None:
        import foxglove
        from foxglove import messages as fm
        from foxglove.channels import LogChannel

        from .scene import SceneWriter

        self._fm = fm
        self.context = foxglove.Context()
        ctx = self.context
        self.domain = np.asarray(domain, dtype=float)
        # SceneUpdate bytes written by .scene.SceneWriter, on the channel SceneUpdateChannel makes
        self.scene = foxglove.Channel(TOPIC_SCENE, schema=fm.SceneUpdate.get_schema(),
                                      message_encoding="protobuf", context=ctx)  # fmt: skip
        self.error = foxglove.Channel(TOPIC_ERROR, schema=_ERROR_SCHEMA, context=ctx)
        self.link = foxglove.Channel(TOPIC_LINK, schema=_LINK_SCHEMA, context=ctx)
        self.events = LogChannel(TOPIC_EVENTS, context=ctx)
        self.faults = foxglove.Channel(TOPIC_FAULTS, schema=_FAULTS_SCHEMA, context=ctx)
        # Bytes go to the SDK's channel itself (what Channel.log does with bytes, without its
        # checks of the message's type): log(data, log_time)
        self._log_scene, self._log_error, self._log_link, self._log_faults = (
            _log_of(c) for c in (self.scene, self.error, self.link, self.faults))
        self._faults: list[dict[str, Any]] = []  # scheduled: spec, kind, sysid, start_s, end_s
        self._fault_phase: list[int] = []  # per fault: 0 not begun, 1 active, 2 over
        self.robot: dict[int, tuple[Any, _Decoder]] = {}
        self.wanted = frozenset(ROBOT_TOPICS)  # the station hands over these frames only
        for mid, topic in ROBOT_TOPICS.items():
            cls = mavlink.mavlink_map[mid]
            self.robot[mid] = (foxglove.Channel(topic, schema=message_schema(cls), context=ctx),
                               _Decoder(cls))  # fmt: skip
        # msgid -> (the log of its channel, its decoder)
        self._robot_log = {mid: (_log_of(c), dec) for mid, (c, dec) in self.robot.items()}
        self.trail_s = trail_s
        self._scene = SceneWriter(self.domain, trail_s, FRAME_ID, ROBOT_RGBA, INTRUDER_RGBA,
                                  CELL_RGBA, DOMAIN_RGBA, FAULT_RGBA)  # fmt: skip
        self._heard: set[int] = set()
        self._state: dict[int, tuple] = {}  # last COVERAGE_STATE per sysid (its wire tuple)
        self._cov = self.robot[_COV][1]
        # flight_state, where the dialect names it: its place in COVERAGE_STATE's wire tuple
        named = {f for f, _, _ in self._cov.enums}
        self._flight_at = self._cov.index["flight_state"] if "flight_state" in named else None
        # the COVERAGE_STATE fields of a robot's metadata: error and mass (floats), neighbours and
        # flags (integers), and the values its label and other pairs are made from
        idx = self._cov.index
        self._label_floats = operator.itemgetter(idx["error"], idx["mass"])
        self._label_ints = [(k, idx.get(k)) for k in ("neighbours", "flags")]
        named = [idx["controller"]]
        if self._flight_at is not None:
            named.append(self._flight_at)
        ints = [at for _, at in self._label_ints if at is not None]
        self._head_key = operator.itemgetter(*named, *named[:1])
        self._after_key = operator.itemgetter(*ints, *named[:1])  # (and the controller: a tuple)
        self._label_key = operator.itemgetter(*named, *ints)
        # (sysid, values) -> text and the pairs around the floats; their parts, by values
        self._labels: dict[tuple, tuple[str, bytes, bytes]] = {}
        self._heads: dict[tuple, tuple[str, bytes]] = {}
        self._after: dict[tuple, bytes] = {}
        self._sysid_pairs: dict[int, tuple[str, bytes]] = {}
        self._sinks: list[Any] = []  # closed with the channels (writers, servers)
        self.pacer: Callable[[float], None] | None = None  # called with t_s before each sample
        self.clock: Callable[[int], None] | None = None  # told each sample's tlog time (a live server)
        self.samples = 0
        self.live = None  # the live server, when there is one

    # ------------------------------------------------------------------ sinks
    def add_sink(self, sink: Any) -> None:
        """Something to close (an MCAP writer, a server) when the channels close."""
        self._sinks.append(sink)

    def close(self) -> None:
        sinks, self._sinks = self._sinks, []
        for s in reversed(sinks):
            if hasattr(s, "close"):
                s.close()
            else:
                s.stop()

    def schedule_faults(self, faults: list[dict[str, Any]]) -> None:
        """Faults the run will apply: dicts with ``spec`` (e.g. ``"radio:3@2+1"``), ``kind``,
        ``sysid`` (None: the ground station), ``start_s`` and ``end_s`` (None: for good).

        Each sample then logs the active ones on ``/faults``, a fault's start and end go to
        ``/events`` (at their own times), and a robot under a fault is drawn grey, the
        fault's kind in its label."""
        self._faults = [dict(f) for f in faults]
        self._fault_phase = [0] * len(self._faults)

    def _active_faults(self, t_us: int, t_s: float) -> list[dict[str, Any]]:
        now_us = round(t_s * 1e6)  # compared in whole µs: 0.1 + 0.1 is not 0.2 in floats
        base_us = t_us - now_us  # tlog time of station time 0
        active = []
        for k, f in enumerate(self._faults):
            start_us = round(f["start_s"] * 1e6)
            end_us = None if f.get("end_s") is None else round(f["end_s"] * 1e6)
            if self._fault_phase[k] == 0 and now_us >= start_us:
                self._fault_phase[k] = 1
                self.event(base_us + start_us, f"fault {f['spec']} begins", "Warning")
            if self._fault_phase[k] == 1 and end_us is not None and now_us >= end_us:
                self._fault_phase[k] = 2
                self.event(base_us + end_us, f"fault {f['spec']} ends")
            if self._fault_phase[k] == 1:
                active.append({"spec": f["spec"], "kind": f["kind"], "sysid": f.get("sysid")})
        return active

    # ------------------------------------------------- GroundStation sink API
    def frames(self, t_us: int, frames: list[Frame]) -> None:
        """Frames the station accepted, at tlog time ``t_us`` (µs)."""
        robot = self._robot_log
        ns = t_us * 1000
        for fr in frames:
            msgid, sysid, compid, _, vals, _ = fr
            ch = robot.get(msgid)
            if ch is None or sysid > _MAX_SYSID:
                continue
            if sysid not in self._heard:
                self._heard.add(sysid)
                self.event(t_us, f"robot {sysid} heard (component {compid})")
            log, dec = ch
            if vals is None:  # not unpacked by the station's reader
                vals = dec.values(fr)
            if msgid == _COV:
                last = self._state.get(sysid)
                at = self._flight_at
                if at is not None and (last is None or last[at] != vals[at]):
                    now = dec.name_of("flight_state", vals)
                    was = "" if last is None else f"{dec.name_of('flight_state', last)} -> "
                    self.event(t_us, f"robot {sysid} flight state {was}{now}")
                self._state[sysid] = vals
            log(dec.text(sysid, compid, vals), ns)

    def sample(self, station: GroundStation, t_us: int, s: Sample, robots: np.ndarray,
               intruders: np.ndarray, robot_ids: list[int]) -> None:  # fmt: skip
        """One ground-station sample at tlog time ``t_us``: scene, E, link statistics."""
        if self.pacer is not None:
            self.pacer(s.t_s)
        if self.clock is not None:
            self.clock(t_us)
        ns = t_us * 1000
        t_s = s.t_s
        exact = type(t_s) is float and math.isfinite(t_s)  # %r writes it as json.dumps does
        active = self._active_faults(t_us, t_s) if self._faults else []
        faulty = {}
        if active or not exact:
            text = json.dumps({"t_s": t_s, "n_active": len(active), "active": active})
            self._log_faults(text.encode(), ns)
            for f in active:
                if f["sysid"] is not None:
                    faulty.setdefault(f["sysid"], []).append(f["kind"])
        else:
            self._log_faults(b'{"t_s": %r, "n_active": 0, "active": []}' % t_s, ns)
        self._log_scene(self.scene_update(t_us, robots, intruders, robot_ids, faulty), ns)
        self._log_error(_error_json(s, exact), ns)
        self._log_link(_link_json(station, t_s, exact), ns)
        self.samples += 1

    def event(self, t_us: int, text: str, level: str = "Info") -> None:
        """A line on ``/events`` (a fault applied, a robot heard) at tlog time ``t_us``."""
        fm = self._fm
        msg = fm.Log(timestamp=self._stamp(t_us), level=getattr(fm.LogLevel, level), message=text,
                     name="swarmcov")  # fmt: skip
        self.events.log(msg, log_time=t_us * 1000)

    # ------------------------------------------------------------- the scene
    def _stamp(self, t_us: int):
        return self._fm.Timestamp(sec=t_us // 1_000_000, nsec=(t_us % 1_000_000) * 1000)

    def _robot_label(self, sysid: int) -> tuple[str, bytes]:
        """A robot's label (its sysid, and its flight state when it has a flight manager) and the
        entity's metadata, (key, value) pairs from its last COVERAGE_STATE (shown when the
        entity is selected), as their bytes (``SceneWriter.meta``): ``sysid``, then, once it
        reported, ``flight_state`` (where the dialect has it), ``controller``, ``error``,
        ``mass``, ``neighbours`` and ``flags``. The text and the pairs around the two floats
        are made once per robot and set of values; the floats' pairs, one %-format."""
        st = self._state.get(sysid)
        if st is None:
            got = self._sysid_pairs.get(sysid)
            if got is None:
                got = self._sysid_pairs[sysid] = (str(sysid), self._scene.pair("sysid", str(sysid)))
            return got
        key = (sysid, self._label_key(st))
        got = self._labels.get(key)
        if got is None:
            if len(self._labels) > 4096:  # a few per robot in a run; never unbounded
                self._labels.clear()
                self._heads.clear()
                self._after.clear()
            got = self._labels[key] = self._label_parts(sysid, st)
        text, before, after = got
        e, m = self._label_floats(st)
        e = repr(e).encode() if e - e == 0.0 else b"None"  # str(_finite(float(v))): None when
        m = repr(m).encode() if m - m == 0.0 else b"None"  # not finite
        # at most 24 bytes each: one-byte lengths
        return text, _LABEL_META % (before, 9 + len(e), len(e), e, 8 + len(m), len(m), m, after)

    def _label_parts(self, sysid: int, st: tuple) -> tuple[str, bytes, bytes]:
        """A robot's label text and its metadata pairs before the error's (sysid, flight state
        where the dialect has it, controller) and after the mass's (neighbours, flags), for
        :meth:`_robot_label`, from the values ``st`` has; each part made once per value."""
        pair, dec = self._scene.pair, self._cov
        key = (sysid, self._head_key(st))
        head = self._heads.get(key)
        if head is None:
            text, pairs = str(sysid), [pair("sysid", str(sysid))]
            if self._flight_at is not None:
                name = dec.name_of("flight_state", st)
                pairs.append(pair("flight_state", name))
                if st[self._flight_at] != 0:  # 0: no flight manager (an ideal vehicle)
                    text = f"{sysid} {name}"
            pairs.append(pair("controller", dec.name_of("controller", st)))
            head = self._heads[key] = (text, b"".join(pairs))
        key = self._after_key(st)
        after = self._after.get(key)
        if after is None:
            after = self._after[key] = b"".join(
                pair(k, str(None if at is None else st[at])) for k, at in self._label_ints)
        return (*head, after)

    def scene_update(self, t_us: int, robots: np.ndarray, intruders: np.ndarray,
                     robot_ids: list[int],
                     faulty: dict[int, list[str]] | None = None) -> bytes:  # fmt: skip
        """The SceneUpdate of one sample (protobuf bytes): every entity, replaced whole (so
        seeking works). ``faulty``: sysid -> kinds of the faults it is under (drawn grey, kinds
        in the label)."""
        return self._scene.update(t_us, robots, intruders, robot_ids, self._robot_label, faulty)


def open_channels(domain: np.ndarray, mcap_path: pathlib.Path | None = None,
                  live_port: int | None = None, live_host: str = "127.0.0.1") -> SwarmChannels:  # fmt: skip
    """The run's channels with an MCAP recording at ``mcap_path`` (overwritten) and/or a live
    WebSocket server on ``live_port``. Raises ImportError without the Foxglove SDK."""
    ch = SwarmChannels(domain)
    if live_port is not None:
        from .foxglove_live import LiveError, start_live

        try:
            ch.live = start_live(ch.context, live_port, live_host)
        except LiveError as e:
            raise VizError(str(e)) from None
        ch.clock = ch.live.time
        ch.add_sink(ch.live)
    if mcap_path is not None:
        try:
            ch.add_sink(open_recording(ch, mcap_path))
        except Exception:
            ch.close()
            raise
    return ch


def open_recording(ch: SwarmChannels, path: pathlib.Path):
    """An MCAP writer on the channels' context (zstd chunks, summary with statistics)."""
    import foxglove

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return foxglove.open_mcap(path, allow_overwrite=True, context=ch.context)
