"""Input recording and bit-exact replay of one firmware (hardware-in-the-loop style).

A recording holds everything that reaches one :class:`~firmware.node.FirmwareNode`
from outside, in the order it arrived, stamped with the firmware's tick time: the
bytes of both links, sensor inputs given on the vehicle interface, the scheduler's
slip and overrun counters (the only inputs a real-time loop adds), every tick, and
the parameters and mission the node was built with. It also holds every byte the
node sent, so a replay can check itself.

A signed firmware's recording holds its signing *parameters* (link id, the epoch
its timestamps count from, the verifier's options) and a fingerprint of the key
(:func:`protocol.signing.key_fingerprint`), never the key: its frames' timestamps
follow from the epoch and the tick times, so a replay given the same key again
(``swarmcov replay FILE --signing-key KEY``) signs and verifies exactly as the
original did, and a replay with a missing or different key is refused.

:func:`replay` builds the same firmware from the header, feeds it the inputs in
order, and compares every byte it sends with the recording. The node is
deterministic (no wall clock, no global RNG), so a healthy firmware reproduces the
original run bit for bit, whether it ran in lockstep or as its own process.

File layout (little-endian)::

    b"SWCREC1\\n"  u32 header length  JSON header
    records: u8 kind  i64 t_us  u32 length  payload
"""

from __future__ import annotations

import json
import pathlib
import struct
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from protocol.signing import SigningConfig, key_fingerprint

from .node import FirmwareNode, Mission

MAGIC = b"SWCREC1\n"
FORMAT = 1
_REC = struct.Struct("<BqI")
_XY = struct.Struct("<dd")
_TIMING = struct.Struct("<II")

TICK = 1
RADIO_IN = 2
VEHICLE_IN = 3
POSITION = 4  # two float64: plane x, y (m)
DETECTIONS = 5  # n x 2 float64
TIMING = 6  # u32 slips, u32 overruns (set before the tick that follows)
RADIO_OUT = 16
VEHICLE_OUT = 17
KIND_NAMES = {TICK: "tick", RADIO_IN: "radio_in", VEHICLE_IN: "vehicle_in", POSITION: "position",
              DETECTIONS: "detections", TIMING: "timing", RADIO_OUT: "radio_out",
              VEHICLE_OUT: "vehicle_out"}  # fmt: skip
OUTPUTS = (RADIO_OUT, VEHICLE_OUT)


class RecordingError(ValueError):
    """The file is not a recording this firmware can replay."""


def _mission_to_json(m: Mission) -> dict:
    return {"domain": np.asarray(m.domain, dtype=float).tolist(), "amp": float(m.amp), "sigma": float(m.sigma),
            "base": float(m.base), "origin": [float(v) for v in m.origin]}  # fmt: skip


def _signing_to_json(cfg: SigningConfig) -> dict:
    """What a replay needs to sign and verify as the recorded firmware did, except the key."""
    return {"key_fingerprint": key_fingerprint(cfg.key), "link_id": cfg.link_id, "epoch": cfg.epoch,
            "require": cfg.require, "allow_unsigned": sorted(cfg.allow_unsigned), "window_s": cfg.window_s}  # fmt: skip


def signing_from_header(header: dict, key: bytes | None) -> SigningConfig | None:
    """The recorded firmware's signing configuration with ``key``; refuses a missing or wrong key."""
    d = header.get("signing")
    if d is None:
        if key is not None:
            raise RecordingError("the recording is of an unsigned firmware: replay it without a signing key")
        return None
    if key is None:
        raise RecordingError(f"the recording is of a signed firmware (key {d.get('key_fingerprint')}): "
                             "give its signing key (--signing-key)")  # fmt: skip
    if key_fingerprint(key) != d.get("key_fingerprint"):
        raise RecordingError(f"signing key {key_fingerprint(key)} is not the recording's "
                             f"(key {d.get('key_fingerprint')})")  # fmt: skip
    try:
        return SigningConfig(key, link_id=d["link_id"], epoch=d["epoch"], require=d["require"],
                             allow_unsigned=frozenset(d["allow_unsigned"]), window_s=d["window_s"])  # fmt: skip
    except (ValueError, KeyError, TypeError) as e:
        raise RecordingError(f"bad signing header ({e})") from None


def _mission_from_json(d: dict) -> Mission:
    return Mission(np.array(d["domain"], dtype=float), d["amp"], d["sigma"], d["base"], tuple(d["origin"]))


class RecordingNode:
    """A :class:`FirmwareNode` whose every input and output is written to ``path``.

    It has the node's interface (``radio_in``, ``vehicle_in``, ``set_position``,
    ``set_detections``, ``tick``, ``setpoint``, ``slips``, ``overruns``; other
    attributes are the node's), so a simulator or a real-time loop uses it in
    place of the node.
    """

    def __init__(
        self,
        path: pathlib.Path | str,
        sysid: int,
        mission: Mission,
        radio_out: Callable[[bytes], None],
        params: dict[str, float] | None = None,
        boot_us: int = 0,
        vehicle_out: Callable[[bytes], None] | None = None,
        meta: dict | None = None,
        signing: SigningConfig | None = None,
    ) -> None:
        self._f = open(path, "wb")  # noqa: SIM115 - closed by close()
        params = {k: float(v) for k, v in (params or {}).items()}
        header = {"format": FORMAT, "sysid": sysid, "boot_us": boot_us, "params": params,
                  "mission": _mission_to_json(mission), "vehicle_link": vehicle_out is not None,
                  "meta": meta or {}}  # fmt: skip
        if signing is not None:
            header["signing"] = _signing_to_json(signing)
        hb = json.dumps(header, sort_keys=True).encode()
        self._f.write(MAGIC + struct.pack("<I", len(hb)) + hb)
        self._now = boot_us
        self._timing = (0, 0)
        self._radio_out = radio_out
        self._vehicle_out = vehicle_out
        vout = None if vehicle_out is None else self._send_vehicle
        self.node = FirmwareNode(sysid, mission, self._send_radio, params, boot_us, signing=signing, vehicle_out=vout)

    def _rec(self, kind: int, t_us: int, payload: bytes = b"") -> None:
        self._f.write(_REC.pack(kind, t_us, len(payload)))
        if payload:
            self._f.write(payload)

    def _send_radio(self, data: bytes) -> None:
        self._rec(RADIO_OUT, self._now, data)
        self._radio_out(data)

    def _send_vehicle(self, data: bytes) -> None:
        self._rec(VEHICLE_OUT, self._now, data)
        self._vehicle_out(data)

    # The node's interface, recorded.
    def radio_in(self, t_us: int, data: bytes) -> None:
        self._now = t_us
        self._rec(RADIO_IN, t_us, data)
        self.node.radio_in(t_us, data)

    def vehicle_in(self, t_us: int, data: bytes) -> None:
        self._now = t_us
        self._rec(VEHICLE_IN, t_us, data)
        self.node.vehicle_in(t_us, data)

    def set_position(self, t_us: int, x: float, y: float) -> bool:
        self._now = t_us
        self._rec(POSITION, t_us, _XY.pack(x, y))
        return self.node.set_position(t_us, x, y)

    def set_detections(self, t_us: int, xy: np.ndarray) -> int:
        self._now = t_us
        self._rec(DETECTIONS, t_us, np.ascontiguousarray(xy, dtype="<f8").reshape(-1, 2).tobytes())
        return self.node.set_detections(t_us, xy)

    def tick(self, t_us: int) -> None:
        self._now = t_us
        node = self.node
        timing = (node.slips, node.overruns)
        if timing != self._timing:
            self._rec(TIMING, t_us, _TIMING.pack(*timing))
            self._timing = timing
        self._rec(TICK, t_us)
        node.tick(t_us)

    @property
    def setpoint(self) -> np.ndarray:
        return self.node.setpoint

    @property
    def slips(self) -> int:
        return self.node.slips

    @slips.setter
    def slips(self, v: int) -> None:
        self.node.slips = v

    @property
    def overruns(self) -> int:
        return self.node.overruns

    @overruns.setter
    def overruns(self, v: int) -> None:
        self.node.overruns = v

    def __getattr__(self, name: str):
        return getattr(self.node, name)

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


@dataclass
class Recording:
    header: dict
    events: list[tuple[int, int, bytes]]  # (kind, t_us, payload) in file order

    @property
    def sysid(self) -> int:
        return int(self.header["sysid"])


def load(path: pathlib.Path | str) -> Recording:
    """Read a recording; a damaged or foreign file raises :class:`RecordingError`."""
    try:
        data = pathlib.Path(path).read_bytes()
    except OSError as e:
        raise RecordingError(f"{path}: {e.strerror or e}") from None
    if not data.startswith(MAGIC) or len(data) < len(MAGIC) + 4:
        raise RecordingError(f"{path}: not a swarmcov recording")
    (hlen,) = struct.unpack_from("<I", data, len(MAGIC))
    i = len(MAGIC) + 4
    try:
        header = json.loads(data[i : i + hlen])
        if header.get("format") != FORMAT:
            raise RecordingError(f"{path}: recording format {header.get('format')!r}, expected {FORMAT}")
        header["sysid"], header["mission"]["domain"]  # required keys
    except (ValueError, KeyError, TypeError) as e:
        raise RecordingError(f"{path}: bad header ({e})") from None
    i += hlen
    events = []
    n = len(data)
    while i < n:
        if n - i < _REC.size:
            raise RecordingError(f"{path}: truncated record at byte {i}")
        kind, t_us, length = _REC.unpack_from(data, i)
        i += _REC.size
        if kind not in KIND_NAMES or n - i < length:
            raise RecordingError(f"{path}: bad record at byte {i - _REC.size}")
        events.append((kind, t_us, data[i : i + length]))
        i += length
    return Recording(header, events)


@dataclass
class ReplayResult:
    match: bool
    ticks: int
    outputs: int  # frames compared
    message: str  # "match: ..." or the first mismatch, one line


def _describe(frame: bytes) -> str:
    if len(frame) >= 10 and frame[0] == 0xFD:
        mid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        return f"msgid {mid} seq {frame[4]} ({len(frame)} B)"
    return f"{len(frame)} B"


def replay(rec: Recording, key: bytes | None = None) -> ReplayResult:
    """Re-run the recorded firmware on its inputs; compare every byte it sends.

    A signed firmware's recording needs its ``key`` (checked against the recorded
    fingerprint; :class:`RecordingError` if missing or wrong)."""
    h = rec.header
    signing = signing_from_header(h, key)
    produced: list[tuple[int, int, bytes]] = []
    now = [h.get("boot_us", 0)]

    def out(kind: int) -> Callable[[bytes], None]:
        return lambda data: produced.append((kind, now[0], bytes(data)))

    try:
        node = FirmwareNode(h["sysid"], _mission_from_json(h["mission"]), out(RADIO_OUT), h.get("params") or {},
                            h.get("boot_us", 0), signing=signing,
                            vehicle_out=out(VEHICLE_OUT) if h.get("vehicle_link") else None)  # fmt: skip
    except (ValueError, KeyError, TypeError) as e:
        raise RecordingError(f"cannot build the recorded firmware: {e}") from None
    expected = [e for e in rec.events if e[0] in OUTPUTS]
    ticks = 0
    for kind, t_us, payload in rec.events:
        now[0] = t_us
        if kind == TICK:
            node.tick(t_us)
            ticks += 1
        elif kind == RADIO_IN:
            node.radio_in(t_us, payload)
        elif kind == VEHICLE_IN:
            node.vehicle_in(t_us, payload)
        elif kind == POSITION:
            node.set_position(t_us, *_XY.unpack(payload))
        elif kind == DETECTIONS:
            node.set_detections(t_us, np.frombuffer(payload, dtype="<f8").reshape(-1, 2))
        elif kind == TIMING:
            node.slips, node.overruns = _TIMING.unpack(payload)
    for k, (exp, got) in enumerate(zip(expected, produced)):
        if exp != got:
            where = f"output #{k} at t_us={exp[1]}"
            if exp[0] != got[0] or exp[1] != got[1]:
                msg = (f"mismatch: {where}: expected {KIND_NAMES[exp[0]]} {_describe(exp[2])}, "
                       f"got {KIND_NAMES[got[0]]} at t_us={got[1]} {_describe(got[2])}")  # fmt: skip
            else:
                byte = next(i for i in range(min(len(exp[2]), len(got[2])) + 1)
                            if i >= min(len(exp[2]), len(got[2])) or exp[2][i] != got[2][i])  # fmt: skip
                msg = (f"mismatch: {where} ({KIND_NAMES[exp[0]]}): expected {_describe(exp[2])}, "
                       f"got {_describe(got[2])}, first differing byte {byte}")  # fmt: skip
            return ReplayResult(False, ticks, k, msg)
    if len(expected) != len(produced):
        k = min(len(expected), len(produced))
        return ReplayResult(False, ticks, k, f"mismatch: the recording has {len(expected)} outputs, "
                                             f"the replay sent {len(produced)}")  # fmt: skip
    n_radio = sum(1 for e in expected if e[0] == RADIO_OUT)
    signed = "" if signing is None else f", signed with key {key_fingerprint(signing.key)}"
    return ReplayResult(True, ticks, len(expected), f"match: sysid {rec.sysid}, {ticks} ticks, {len(expected)} "
                        f"frames ({n_radio} radio, {len(expected) - n_radio} vehicle) identical{signed}")  # fmt: skip
