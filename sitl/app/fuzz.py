"""``swarmcov fuzz``: valid, mutated and random MAVLink at every input, invariants after every batch.

Targets (each gets ``--frames`` frames, in datagrams of 1 to 8 frames):

* ``radio``: a robot's radio (the compiled receive task): positions, centroids and
  flags from real and hostile sysids (0, 255, absurd and non-finite values), PARAM
  and command frames, other traffic;
* ``radio-signed``: the same robot with MAVLink 2 signing: correctly signed frames,
  unsigned ones, forged signatures, replays, and a forged frame with timestamp 1e12
  before a legitimate stream goes on;
* ``vehicle`` and ``vehicle-signed``: the vehicle link of an ideal vehicle (own position,
  detections; ``COV_VEHICLE`` 0, so the last valid own position is an exact oracle);
* ``companion``: ``COV_VEHICLE`` 1, the node as component 191 of a PX4-like simulated
  autopilot (:class:`sitl.sim.autopilot.SimAutopilot`) that it flies to COVER: hostile
  autopilot frames (heartbeats, positions, origin, home, landed state, acks,
  detections, status, targeted commands, from its own and other components and
  systems) on the vehicle link, commands, PARAM_SETs and ground-station heartbeats
  for the autopilot and the companion on the radio; the flight manager, the frame
  alignment and the routing between the links run on every frame;
* ``gcs``: the ground station (COVERAGE_STATE with any E_i, everything else);
* ``params``: the PARAM and command service (PARAM_SET of every type, range,
  target and name; PARAM_REQUEST_*; COMMAND_LONG / COMMAND_INT with random fields).

Mutations: bit flips, truncation, random bytes after an STX, a lying length byte,
concatenations, random garbage. After every batch the invariants of
docs/survival.md are checked against an independent parse of the same bytes
(:class:`protocol.codec.FrameReader`); a violation is recorded with its batch.
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from firmware import control as C
from firmware.node import FirmwareNode, Mission
from firmware.params import INT, PARAMS, param_index
from firmware.state import NBR_TABLE_FIELDS
from groundstation.station import GroundStation
from groundstation.station import Mission as GcsMission
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import COVERAGE_COMPID, FrameReader, endpoint, wire_index
from protocol.signing import SigningConfig

TARGETS = ("radio", "radio-signed", "vehicle", "vehicle-signed", "gcs", "params", "companion")
BATCH = 1000  # frames between invariant checks
OWN = 1  # the fuzzed robot's sysid
REAL = range(2, 12)  # sysids of the real neighbours
HOSTILE = (0, 255, 12, 77, 200, 254)  # ids that send garbage (0 and 255 are never robots)
SQUARE = np.array([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]])
KEY = b"\x5a" * 32
WRONG_KEY = b"\xa5" * 32
_LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_PSET = mavlink.MAVLINK_MSG_ID_PARAM_SET
_COV = mavlink.MAVLINK_MSG_ID_COVERAGE_STATE
_LPN_X = wire_index(mavlink.MAVLink_local_position_ned_message, "x")
_LPN_Y = wire_index(mavlink.MAVLink_local_position_ned_message, "y")
_PS_SYS = wire_index(mavlink.MAVLink_param_set_message, "target_system")
_PS_COMP = wire_index(mavlink.MAVLink_param_set_message, "target_component")
_PS_ID = wire_index(mavlink.MAVLink_param_set_message, "param_id")
_PS_TYPE = wire_index(mavlink.MAVLink_param_set_message, "param_type")
_REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
_INT32 = mavlink.MAV_PARAM_TYPE_INT32
_WEIRD = (float("nan"), float("inf"), -float("inf"), 1e9, -1e9, 3.4e38, 1e5, -1e-45)
_LIMIT = 1e5
# Commands a robot or its companion answers: message requests and intervals, capabilities,
# mission start, arm, mode, land, return, reboot, take-off, data streams.
_COMMANDS = (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
             mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
             mavlink.MAV_CMD_MISSION_START, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE,
             mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_TAKEOFF,
             mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION)


def _discard(data: bytes) -> None:
    """The fuzzed robot's transmitter: nobody listens (a list would grow with its answers)."""


def _rss_mib() -> float:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return math.nan


@dataclass
class Report:
    target: str
    frames: int = 0
    datagrams: int = 0
    exceptions: int = 0
    violations: int = 0
    first: list[str] = field(default_factory=list)  # the first few, with their batch
    slowest_us: float = 0.0  # wall clock (on a shared machine: includes being descheduled)
    slowest_cpu_us: float = 0.0  # this thread's CPU time
    rss_start_mib: float = math.nan
    rss_end_mib: float = math.nan
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)  # target-specific counts

    def fail(self, batch: int, what: str) -> None:
        self.violations += 1
        if len(self.first) < 5:
            self.first.append(f"batch {batch}: {what}")

    def feed(
        self, batch: int, fn: Callable[[int, bytes], object], t_us: int, data: bytes, k: int
    ) -> None:
        """Give ``fn`` one datagram of ``k`` frames at ``t_us``: an exception it raises is
        counted (the first few kept, with their batch); after the first batch (compiled
        kernels and caches warm) its wall and CPU time are kept if the slowest."""
        t0 = time.perf_counter()
        c0 = time.thread_time()
        try:
            fn(t_us, data)
        except Exception:
            self.exceptions += 1
            if len(self.first) < 5:
                self.first.append(f"batch {batch}: {traceback.format_exc(limit=3)}")
        if batch:
            self.slowest_us = max(self.slowest_us, (time.perf_counter() - t0) * 1e6)
            self.slowest_cpu_us = max(self.slowest_cpu_us, (time.thread_time() - c0) * 1e6)
        self.datagrams += 1
        self.frames += k

    def as_dict(self) -> dict[str, Any]:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in self.__dict__.items()}

    def mark_rss(self, batch: int) -> None:
        """RSS after the first batch (kernels, caches and pools warm): the start of "memory flat"."""
        if batch == 1:
            self.rss_start_mib = _rss_mib()


class _Frames:
    """Frame makers for the fuzz: valid frames with random (often hostile) fields."""

    def __init__(self, rng: np.random.Generator, signing: SigningConfig | None = None) -> None:
        self.rng = rng
        self.out: list[bytes] = []
        self.mavs: dict[tuple[int, int, bytes | None], Any] = {}
        self.signing = signing
        self.t_us = 0

    def mav(self, sysid: int, comp: int = 1, key: bytes | None = None):
        m = self.mavs.get((sysid, comp, key))
        if m is None:
            m = endpoint(sysid, comp, self.out.append)
            if key is not None:
                m.signing.secret_key = key
                m.signing.link_id = sysid & 0xFF
                m.signing.timestamp = self.signing.timestamp(0) if self.signing else 1
                m.signing.sign_outgoing = True
            self.mavs[(sysid, comp, key)] = m
        if key is not None and self.signing is not None:
            m.signing.timestamp = max(m.signing.timestamp, self.signing.timestamp(self.t_us))
        return m

    def take(self) -> bytes:
        b = self.out[-1]
        self.out.clear()
        return b

    def num(self) -> float:
        r = self.rng
        return float(r.choice(_WEIRD)) if r.random() < 0.15 else float(r.uniform(-6.0, 6.0))

    def lpn(self, sysid: int, key: bytes | None = None) -> bytes:
        self.mav(sysid, 1, key).local_position_ned_send(int(self.rng.integers(0, 2**31)), self.num(), self.num(),
                                                         0.0, self.num(), self.num(), 0.0)  # fmt: skip
        return self.take()

    def cov(self, sysid: int, key: bytes | None = None) -> bytes:
        r = self.rng
        flags = int(r.choice([1, 1, 1, 4, 0, int(r.integers(0, 256))]))
        e = float(r.choice([0.1, -1.0, 3.4e38, float("nan"), float(r.uniform(0, 10))]))
        self.mav(sysid, 1, key).coverage_state_send(1, self.num(), self.num(), self.num(), self.num(), 3.0, e,
                                                     0.0, 0.0, 0.0, 0.0, 0, 1, 0, 4, flags)  # fmt: skip
        return self.take()

    def param_set(self, sysid: int, key: bytes | None = None) -> bytes:
        r = self.rng
        p = PARAMS[int(r.integers(0, len(PARAMS)))]
        name = p.name.encode() if r.random() < 0.9 else bytes(r.integers(32, 127, int(r.integers(1, 17))).tolist())
        target = OWN if r.random() < 0.8 else int(r.choice([0, 2, 255]))
        comp = int(r.choice([1, 1, 1, 0, 190, 191]))
        ptype = int(r.choice([_REAL32, _INT32, _REAL32, 1, 2, 8, 10, 11]))
        lo, hi = p.lo, p.hi
        v = float(r.choice([r.uniform(lo, hi), r.uniform(lo - 10, hi + 10), p.default, float("nan"), 1e30]))
        if p.kind == INT and ptype == _INT32 and r.random() < 0.7 and math.isfinite(v) and abs(v) < 2**31:
            v = float(np.frombuffer(np.int32(round(v)).tobytes(), np.float32)[0])  # bytewise
        self.mav(sysid, 190, key).param_set_send(target, comp, name, v, ptype)
        return self.take()

    def other(self, sysid: int, key: bytes | None = None) -> bytes:
        r = self.rng
        m = self.mav(sysid, int(r.choice([1, 190])), key)
        k = int(r.integers(0, 7))
        if k == 0:
            m.heartbeat_send(int(r.integers(0, 40)), int(r.integers(0, 20)), 0, 0, 4)
        elif k == 1:
            m.global_position_int_send(1, int(r.integers(-2**31, 2**31)), 0, 0, 0, 0, 0, 0, 0)
        elif k == 2:
            m.param_request_list_send(int(r.choice([0, OWN, 9])), int(r.choice([0, 1])))
        elif k == 3:
            m.param_request_read_send(OWN, 1, b"CTL_VMAX", int(r.integers(-3, len(PARAMS) + 3)))
        elif k == 4:
            m.command_long_send(int(r.choice([0, OWN, 7])), int(r.choice([0, 1, 191])), self.command(),
                                0, *[self.cmd_param() for _ in range(7)])  # fmt: skip
        elif k == 5:
            m.command_int_send(OWN, int(r.choice([0, 1, 191])), 0, self.command(), 0, 0,
                               *[self.cmd_param() for _ in range(4)],
                               int(r.integers(-2**31, 2**31)), int(r.integers(-2**31, 2**31)), self.cmd_param())  # fmt: skip
        else:
            m.request_data_stream_send(int(r.choice([0, OWN])), int(r.choice([0, 1, 191])), int(r.integers(0, 256)),
                                       int(r.integers(0, 65536)), int(r.integers(0, 3)))  # fmt: skip
        return self.take()

    def command(self) -> int:
        """Half the time a command the robot implements (or refuses by name), else any id."""
        r = self.rng
        if r.random() < 0.5:
            return int(r.choice(_COMMANDS))
        return int(r.integers(0, 65536))

    def cmd_param(self) -> float:
        r = self.rng
        if r.random() < 0.3:
            return float(r.choice([0.0, 1.0, -1.0, 2.0, 30.0, 33.0, 245.0, 20000.0, 1e6, 50000.0, 59000.0]))
        return self.num()

    def detection(self, sysid: int, key: bytes | None = None) -> bytes:
        r = self.rng
        n = int(r.integers(0, 20))
        xs = [self.num() for _ in range(16)]
        ys = [self.num() for _ in range(16)]
        self.mav(sysid, 1, key).coverage_detection_send(1, xs, ys, n)
        return self.take()

    def autopilot(self, sysid: int, comp: int) -> bytes:
        """What an autopilot says on its vehicle link, with hostile fields: HEARTBEAT, positions,
        EKF origin, home, landed state, acks, status, and targeted frames for the radio."""
        r = self.rng
        m = self.mav(sysid, comp)
        k = int(r.integers(0, 10))
        i32 = lambda: int(r.choice([-(2**31), 2**31 - 1, 0, 473_977_420, 85_455_940, 488_000,  # noqa: E731
                                     int(r.integers(-(2**31), 2**31))]))  # fmt: skip
        if k == 0:  # mostly what a PX4 flying OFFBOARD says (so the flight goes on); else anything
            if r.random() < 0.9:
                m.heartbeat_send(2, 12, 0x81 | 0x08, 6 << 16, int(r.choice([4, 4, 3, 5])))
            else:
                m.heartbeat_send(int(r.integers(0, 256)), int(r.choice([12, 3, 0, 8, int(r.integers(0, 256))])),
                                 int(r.integers(0, 256)), int(r.integers(0, 2**32)), int(r.integers(0, 256)))  # fmt: skip
        elif k <= 2:
            m.local_position_ned_send(int(r.integers(0, 2**32)), self.num(), self.num(), self.num(), self.num(),
                                      self.num(), self.num())  # fmt: skip
        elif k == 3:
            m.gps_global_origin_send(i32(), i32(), i32())
        elif k == 4:
            m.home_position_send(i32(), i32(), i32(), self.num(), self.num(), self.num(),
                                 [self.num(), 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)  # fmt: skip
        elif k == 5:
            m.extended_sys_state_send(int(r.integers(0, 256)), 2 if r.random() < 0.9 else int(r.integers(0, 256)))
        elif k == 6:
            m.command_ack_send(self.command(), int(r.integers(0, 256)), int(r.integers(0, 256)), i32(),
                               int(r.choice([0, sysid, 255])), int(r.choice([0, 191, 190, 1])))  # fmt: skip
        elif k == 7:
            return self.detection(sysid)
        elif k == 8:  # untargeted status (forwarded to the radio) or not
            if r.random() < 0.5:
                m.statustext_send(int(r.integers(0, 256)), bytes(r.integers(0, 256, 50).tolist()))
            else:
                u16 = lambda: int(r.integers(0, 65536))  # noqa: E731
                m.sys_status_send(int(r.integers(0, 2**32)), int(r.integers(0, 2**32)), int(r.integers(0, 2**32)),
                                  u16(), u16(), int(r.integers(-(2**15), 2**15)), int(r.integers(-128, 128)),
                                  u16(), u16(), u16(), u16(), u16(), u16())  # fmt: skip
        else:  # targeted: at the ground station, the companion, everyone, another system
            m.param_value_send(b"MPC_XY_VEL_MAX", self.num(), 9, 900, 1) if r.random() < 0.3 else (
                m.command_long_send(int(r.choice([255, sysid, 0, 9])), int(r.choice([190, 191, 0, 1])),
                                    self.command(), 0, *[self.cmd_param() for _ in range(7)]))  # fmt: skip
        return self.take()


def mutate(rng: np.random.Generator, frame: bytes, pool: list[bytes]) -> bytes:
    """One damaged version of ``frame`` (or garbage)."""
    b = bytearray(frame)
    k = int(rng.integers(0, 7))
    if k == 0:
        for _ in range(int(rng.integers(1, 4))):
            b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
    elif k == 1:
        b = b[: int(rng.integers(0, len(b)))]
    elif k == 2:
        b = bytearray(b"\xfd" + rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
    elif k == 3:
        b[1] = int(rng.integers(0, 256))
    elif k == 4:
        b = b + bytearray(pool[int(rng.integers(0, len(pool)))])[: int(rng.integers(1, 40))]
    elif k == 5:
        b = bytearray(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8).tobytes())
    else:
        b[int(rng.integers(0, len(b)))] = 0xFD
    return bytes(b)


def _datagrams(rng: np.random.Generator, make: Callable[[], tuple[bytes, bool]], n_frames: int):
    """Yield (datagram, frames in it, all frames intact) until ``n_frames`` are made."""
    pool: list[bytes] = []
    made = 0
    while made < n_frames:
        k = int(min(rng.integers(1, 9), n_frames - made))
        parts = []
        for _ in range(k):
            f, _ = make()
            if len(pool) < 512:
                pool.append(f)
            else:
                pool[int(rng.integers(0, 512))] = f
            parts.append(mutate(rng, f, pool) if rng.random() < 0.4 else f)
        made += k
        yield b"".join(parts), k


def _check_node(rep: Report, batch: int, node: FirmwareNode, senders: set[int]) -> None:
    ux, uy = node.setpoint.tolist()
    vmax = node.params.get("CTL_VMAX")
    if not (math.isfinite(ux) and math.isfinite(uy) and math.hypot(ux, uy) <= vmax * (1 + 1e-5)):
        rep.fail(batch, f"setpoint {ux}, {uy} (CTL_VMAX {vmax})")
    n = node.n_nbr
    for s in node.nbr_id[:n].tolist():
        if s not in senders:
            rep.fail(batch, f"table entry from sysid {s}, which sent no valid position")
    xy = np.concatenate((node.nbr_xy[:n], node.rec["nbr_heard"][:n]))  # the law's and the heard
    if not (np.all(np.isfinite(xy)) and np.all(np.abs(xy) < _LIMIT)):
        rep.fail(batch, "a table position is non-finite or absurd")
    cen = node.nbr_cen[:n]
    if not np.all(np.abs(cen) < _LIMIT):
        rep.fail(batch, "a table centroid is non-finite or absurd")
    for p, v in zip(PARAMS, node.params.values.tolist(), strict=True):
        if not (math.isfinite(v) and p.lo <= v <= p.hi):
            rep.fail(batch, f"{p.name} = {v} outside [{p.lo}, {p.hi}]")


def _addressed_sets(frames, comps: tuple[int, ...] = (0, 1)) -> set[str]:
    """Names of CRC-valid PARAM_SETs to this robot (component in ``comps``) whose param_type
    it accepts for the name."""
    names = set()
    for fr in frames:
        if fr.msgid != _PSET or fr.fields is None:
            continue
        f = fr.fields
        name = f[_PS_ID].split(b"\0", 1)[0].decode("ascii", "replace")
        if f[_PS_SYS] != OWN or f[_PS_COMP] not in comps:
            continue
        try:
            p = PARAMS[param_index(name)]
        except Exception:
            continue
        if f[_PS_TYPE] == _REAL32 or (p.kind == INT and f[_PS_TYPE] == _INT32):
            names.add(name)
    return names


def _node_maker(rng: np.random.Generator, fm: _Frames, signed: bool, vehicle: bool,
                params_only: bool) -> Callable[[], tuple[bytes, bool]]:  # fmt: skip
    """The next frame of a node target: own-sysid and hostile positions and detections on
    the vehicle link; on the radio, real and hostile senders, some unsigned or forged."""
    good_key = KEY if signed else None

    def make() -> tuple[bytes, bool]:
        r = rng.random()
        if vehicle:
            sysid = OWN if r < 0.8 else int(rng.choice([2, 0, 255]))
            return (fm.lpn(sysid, good_key) if rng.random() < 0.5 else fm.detection(sysid, good_key)), True
        sysid = int(rng.choice(REAL)) if r < 0.7 else int(rng.choice(HOSTILE))
        key = good_key
        if signed and rng.random() < 0.2:
            key = None if rng.random() < 0.5 else WRONG_KEY  # unsigned or forged: must have no effect
        if params_only:
            return (fm.param_set(sysid, key) if rng.random() < 0.7 else fm.other(sysid, key)), True
        k = rng.random()
        if k < 0.45:
            return fm.lpn(sysid, key), True
        if k < 0.7:
            return fm.cov(sysid, key), True
        if k < 0.8:
            return fm.param_set(sysid, key), True
        return fm.other(sysid, key), True

    return make


def _oracle(
    frames: list, vehicle: bool, own: tuple[float, float], senders: set[int]
) -> tuple[float, float]:
    """From the reference parse of a datagram: the own position a correct vehicle link keeps
    (returned) and the senders whose valid position a correct radio keeps (added)."""
    for fr in frames:
        if vehicle and fr.msgid == _LPN and fr.fields is not None and fr.sysid == OWN:
            x, y = fr.fields[_LPN_Y], fr.fields[_LPN_X]
            if -_LIMIT < x < _LIMIT and -_LIMIT < y < _LIMIT:
                own = (float(np.float32(x)), float(np.float32(y)))
        if fr.msgid == _LPN and fr.fields is not None and fr.sysid not in (0, 255, OWN):
            x, y = fr.fields[_LPN_Y], fr.fields[_LPN_X]
            if -_LIMIT < x < _LIMIT and -_LIMIT < y < _LIMIT:
                senders.add(fr.sysid)
    return own


def _tick_batch(rep: Report, batch: int, node: FirmwareNode, t_us: int, vehicle: bool) -> int:
    """Five node ticks at the end of a batch (an exception is counted, not raised); returns
    the time after them."""
    try:
        for _ in range(5):
            if not vehicle:
                node.set_position(t_us, 0.5, 0.5)
            node.tick(t_us)
            t_us += node.period_us
    except Exception:
        rep.exceptions += 1
        if len(rep.first) < 5:
            rep.first.append(f"batch {batch} tick: {traceback.format_exc(limit=3)}")
    return t_us


def _check_params(rep: Report, batch: int, node: FirmwareNode, batch_frames: list,
                  before: np.ndarray) -> np.ndarray:  # fmt: skip
    """Each parameter changed since ``before`` had a well-formed PARAM_SET in the batch; the
    values now, for the next batch."""
    allowed = _addressed_sets(batch_frames)
    now_vals = node.params.values
    for i in np.flatnonzero(now_vals != before).tolist():
        if PARAMS[i].name not in allowed:
            rep.fail(batch, f"{PARAMS[i].name} changed without a well-formed PARAM_SET for it")
    return now_vals.copy()


def _check_replays(rep: Report, batch: int, node: FirmwareNode, t_us: int, replay: list[bytes],
                   vehicle: bool) -> None:  # fmt: skip
    """Replays of legitimate signed datagrams change neither the table nor the parameters."""
    snap = [node.rec[f].copy() for f in NBR_TABLE_FIELDS] + [node.params.values.copy()]
    for d in replay:
        node.radio_in(t_us, d) if not vehicle else node.vehicle_in(t_us, d)
    after = [node.rec[f] for f in NBR_TABLE_FIELDS] + [node.params.values]
    if not all(np.array_equal(a, b) for a, b in zip(snap, after, strict=True)):
        rep.fail(batch, "a replayed datagram changed the table or the parameters")
    replay.clear()


def _check_forged_timestamp(rep: Report, batch: int, node: FirmwareNode, fm: _Frames,
                            rng: np.random.Generator, t_us: int, senders: set[int]) -> int:  # fmt: skip
    """A forged frame with timestamp 1e12 on a real stream, then that stream goes on: its next
    legitimate frame is still accepted. Returns the time after."""
    s = int(rng.choice(REAL))
    m = fm.mav(s, 1, WRONG_KEY)
    m.signing.timestamp = 10**12
    m.local_position_ned_send(1, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    node.radio_in(t_us, fm.take())
    t_us += 1000
    fm.t_us = t_us
    m2 = fm.mav(s, 1, KEY)
    m2.local_position_ned_send(1, 0.25, -0.25, 0.0, 0.0, 0.0, 0.0)
    node.radio_in(t_us, fm.take())
    slot = node.slot_of(s)
    if slot < 0 or node.nbr_t_pos[slot] != t_us:
        rep.fail(batch, f"sysid {s}'s legitimate frame after a 1e12 forgery was refused")
    senders.add(s)
    return t_us


def _run_node_target(rep: Report, n_frames: int, rng: np.random.Generator, signed: bool, vehicle: bool,
                     params_only: bool) -> None:  # fmt: skip
    sig = SigningConfig(KEY, link_id=OWN) if signed else None
    # COV_VEHICLE 0: the vehicle link carries the vehicle's own plane-frame position (the
    # ideal vehicle), so the own position has an exact oracle; a companion's goes through
    # its flight manager's frame alignment first.
    node = FirmwareNode(OWN, Mission(SQUARE), _discard, {"CTL_MODE": C.MODE_SCAT, "COV_VEHICLE": 0}, signing=sig,
                        vehicle_out=(lambda b: None) if vehicle else None)  # fmt: skip
    fm = _Frames(rng, sig)
    senders: set[int] = set()
    t_us = 0
    node.set_position(0, 0.5, 0.5)
    own = (0.5, 0.5)
    make = _node_maker(rng, fm, signed, vehicle, params_only)
    feed = node.vehicle_in if vehicle else node.radio_in
    verifier = sig.verifier() if signed else None
    ref = FrameReader(wanted=(_LPN, _PSET, _COV), datagram=True, verifier=verifier)
    batch = 0
    in_batch = 0
    batch_frames: list = []
    before = node.params.values.copy()
    replay: list[bytes] = []
    rss_mark = None
    for data, k in _datagrams(rng, make, n_frames):
        t_us += 2_000
        fm.t_us = t_us
        # the reference parse first: what a correct receiver accepts from these bytes
        frames = ref.feed(data, sig.timestamp(t_us) if signed else None)
        batch_frames += frames
        own = _oracle(frames, vehicle, own, senders)
        if signed and len(replay) < 64 and rng.random() < 0.05:
            replay.append(data)
        rep.feed(batch, feed, t_us, data, k)
        in_batch += k
        if in_batch < BATCH:
            continue
        # --- end of a batch: tick, then check
        in_batch = 0
        t_us = _tick_batch(rep, batch, node, t_us, vehicle)
        if vehicle:
            z = tuple(node.z.tolist())
            if z != own:  # the last valid own-sysid position, nothing else
                rep.fail(batch, f"own position {z}, the last valid one sent was {own}")
            if not np.all(np.isfinite(node.intr[: node.n_intr])):
                rep.fail(batch, "a non-finite detection was kept")
        _check_node(rep, batch, node, senders if not vehicle else set())
        before = _check_params(rep, batch, node, batch_frames, before)
        batch_frames = []
        if signed and replay:  # replays of legitimate datagrams: no effect at all
            _check_replays(rep, batch, node, t_us, replay, vehicle)
        if signed and not vehicle and batch % 10 == 0:
            t_us = _check_forged_timestamp(rep, batch, node, fm, rng, t_us, senders)
        if batch == 1:
            rss_mark = _rss_mib()
        batch += 1
    rep.rss_start_mib = rss_mark if rss_mark is not None else _rss_mib()
    rep.rss_end_mib = _rss_mib()


def _run_gcs_target(rep: Report, n_frames: int, rng: np.random.Generator) -> None:
    gcs = GroundStation(GcsMission(SQUARE))
    fm = _Frames(rng)
    t_us = 0
    robots = np.array([[1.0, 1.0], [-1.0, -1.0]])

    def make() -> tuple[bytes, bool]:
        sysid = int(rng.choice(REAL)) if rng.random() < 0.7 else int(rng.choice(HOSTILE))
        k = rng.random()
        return (fm.cov(sysid) if k < 0.6 else fm.lpn(sysid) if k < 0.8 else fm.other(sysid)), True

    batch = in_batch = 0
    rss_mark = None
    for data, k in _datagrams(rng, make, n_frames):
        t_us += 2_000
        rep.feed(batch, gcs.receive, t_us, data, k)
        in_batch += k
        if in_batch < BATCH:
            continue
        in_batch = 0
        try:
            s = gcs.sample(t_us * 1e-6, robots, np.zeros((0, 2)))
        except Exception:
            rep.exceptions += 1
            continue
        bound = gcs._E_max * len(gcs.reported_E)
        if not (math.isfinite(s.E_reported) and 0.0 <= s.E_reported <= bound + 1e-9):
            rep.fail(batch, f"E_reported {s.E_reported}")
        if not math.isfinite(s.E_true):
            rep.fail(batch, f"E_true {s.E_true}")
        if any(not 1 <= sid <= 254 for sid in gcs.reported_E):
            rep.fail(batch, "a report from a non-robot sysid is summed")
        if batch == 1:
            rss_mark = _rss_mib()
        batch += 1
    rep.rss_start_mib = rss_mark if rss_mark is not None else _rss_mib()
    rep.rss_end_mib = _rss_mib()


_GCS_HB = mavlink.MAV_TYPE_GCS
_COMPANION = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
# Untargeted autopilot messages the routing rules let through to the radio (docs/companion.md):
# status, never the vehicle-local positions.
_STATUS_TO_RADIO = frozenset(("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "STATUSTEXT", "PARAM_VALUE",
                              "AUTOPILOT_VERSION"))  # fmt: skip
_TARGET_FIELDS = {mid: (cls.ordered_fieldnames.index("target_system"),
                        cls.ordered_fieldnames.index("target_component")
                        if "target_component" in cls.ordered_fieldnames else -1)
                  for mid, cls in mavlink.mavlink_map.items() if "target_system" in cls.ordered_fieldnames}  # fmt: skip
_HB_TYPE = wire_index(mavlink.MAVLink_heartbeat_message, "type")
_RESTART_BATCHES = 50  # a fresh robot and autopilot this often: every flight phase gets fuzzed


def _target(fr) -> tuple[int, int] | None:
    """(target_system, target_component) of a decoded frame, from pymavlink's field lists."""
    t = _TARGET_FIELDS.get(fr.msgid)
    if t is None:
        return None
    return fr.fields[t[0]], (fr.fields[t[1]] if t[1] >= 0 else 0)


def _may_reach_radio(fr) -> bool:
    """The routing rules from the vehicle link to the radio: a frame of this system's other
    components, targeted anywhere but this companion, or untargeted status."""
    if fr.sysid != OWN or fr.compid == _COMPANION:
        return False
    tgt = _target(fr)
    if tgt is None:
        return mavlink.mavlink_map[fr.msgid].msgname in _STATUS_TO_RADIO
    return tgt != (OWN, _COMPANION)


def _may_reach_vehicle(fr) -> bool:
    """... and from the radio to the vehicle link: another system's frame for this system (or
    every system) and a component other than this companion, or a ground station's HEARTBEAT."""
    if fr.sysid == OWN:
        return False
    tgt = _target(fr)
    if tgt is None:
        return fr.msgid == mavlink.MAVLINK_MSG_ID_HEARTBEAT and fr.fields[_HB_TYPE] == _GCS_HB
    return tgt[0] in (0, OWN) and tgt[1] != _COMPANION


class _CompanionRig:
    """A companion node (COV_VEHICLE 1) and its PX4-like simulated autopilot, flown by the tick."""

    def __init__(self, seed: int) -> None:
        from ..sim.autopilot import SimAutopilot

        self.to_radio: list[bytes] = []
        self.to_vehicle: list[bytes] = []
        self.from_ap: list[bytes] = []
        params = {"CTL_MODE": C.MODE_SCAT, "COV_VEHICLE": 1, "COV_AUTO_START": 1, "COV_COVER_S": 0.0}
        self.node = FirmwareNode(OWN, Mission(SQUARE), self.to_radio.append, params,
                                 vehicle_out=self.to_vehicle.append)  # fmt: skip
        self.vmax = self.node.params.get("CTL_VMAX")
        self.ap = SimAutopilot(OWN, "px4", self.from_ap.append, xy_m=(0.5, 0.5), mission_origin=Mission.origin,
                               vmax_mps=self.vmax, rng=np.random.default_rng(seed))  # fmt: skip
        self.wind = np.zeros(2)

    def autopilot_bytes(self) -> bytes:
        b = b"".join(self.from_ap)
        self.from_ap.clear()
        return b

    def fly(self, t_us: int) -> None:
        """The node ticks; the autopilot hears what it sent on the vehicle link and flies."""
        node = self.node
        node.tick(t_us)
        out = b"".join(self.to_vehicle[self._seen_v :])
        self._seen_v = len(self.to_vehicle)
        if out:
            self.ap.receive(t_us, out)
        self.ap.step(t_us, node.period_us * 1e-6, self.wind)

    _seen_v = 0

    def take_outputs(self) -> tuple[bytes, bytes]:
        r, v = b"".join(self.to_radio), b"".join(self.to_vehicle)
        self.to_radio.clear()
        self.to_vehicle.clear()
        self._seen_v = 0
        return r, v


def _check_companion_out(rep: Report, batch: int, data: bytes, allowed: set[bytes], vmax: float,
                         link: str) -> None:  # fmt: skip
    """What the companion sent on one link in a batch: every frame whole and CRC-valid; a frame
    that is not its own is a byte-for-byte copy of one the routing rules let through; its own
    have finite values and velocity setpoints within CTL_VMAX."""
    rd = FrameReader(wanted=tuple(mavlink.mavlink_map), datagram=True)
    frames = rd.feed(data)
    if rd.frames_bad or rd.unknown:
        rep.fail(batch, f"{link}: the companion sent {rd.frames_bad + rd.unknown} damaged frame(s)")
    dec = mavlink.MAVLink(None)
    for fr in frames:
        if fr.raw in allowed:
            continue
        if fr.sysid != OWN or fr.compid not in (_COMPANION, COVERAGE_COMPID):
            rep.fail(batch, f"{link}: forwarded {mavlink.mavlink_map[fr.msgid].msgname} from "
                            f"{fr.sysid}/{fr.compid}, which the routing rules do not let through")  # fmt: skip
            continue
        d = dec.decode(bytearray(fr.raw)).to_dict()
        name = d["mavpackettype"]
        nan_ok = ()
        if name == "COMMAND_LONG" and d["command"] == mavlink.MAV_CMD_NAV_TAKEOFF:
            nan_ok = ("param4", "param5", "param6")  # NaN: "current" (MAV_CMD_NAV_TAKEOFF)
        for k, v in d.items():
            for x in v if isinstance(v, list) else (v,):
                if isinstance(x, float) and k not in nan_ok and not math.isfinite(x):
                    rep.fail(batch, f"{link}: {name}.{k} = {x}")
        if name == "SET_POSITION_TARGET_LOCAL_NED" and not d["type_mask"] & mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE:
            if not math.hypot(d["vx"], d["vy"]) <= vmax * (1 + 1e-5):
                rep.fail(batch, f"vehicle: velocity setpoint {d['vx']}, {d['vy']} above CTL_VMAX {vmax}")


class _CompanionFuzz:
    """The ``companion`` target's run: a robot flown to COVER, a fuzzed datagram per tick on
    one of its links, the checks of every batch; a fresh robot every ``_RESTART_BATCHES``."""

    def __init__(self, rep: Report, rng: np.random.Generator) -> None:
        self.rep, self.rng = rep, rng
        self.fm = _Frames(rng)
        self.oracle = FrameReader(wanted=tuple(mavlink.mavlink_map), datagram=True)  # an independent parse
        self.rig: _CompanionRig | None = None
        self.rig_batch = self.batch = self.t_us = 0
        self.to_radio: set[bytes] = set()  # frames the routing rules let through, this batch
        self.to_vehicle: set[bytes] = set()
        self.frames_in: list = []  # what the radio delivered, this batch
        self.vehicle = True  # the link of the datagram being made
        self.tally = {"forwarded_to_radio": 0, "forwarded_to_vehicle": 0, "flight_transitions": 0}
        self.visited: set[int] = set()

    def make(self) -> tuple[bytes, bool]:
        rng, fm = self.rng, self.fm
        r = rng.random()
        if self.vehicle:  # the vehicle link: mostly the autopilot's own system and component
            sysid = OWN if r < 0.85 else int(rng.choice([2, 0, 255]))
            comp = int(rng.choice([1, 1, 1, 1, 0, 190, 191, 250]))
            return fm.autopilot(sysid, comp), True
        sysid = int(rng.choice([255, 255, *REAL])) if r < 0.8 else int(rng.choice(HOSTILE))
        k = rng.random()
        if k < 0.15:  # a ground station's (or an impostor's) heartbeat: routed to the autopilot
            fm.mav(sysid, 190).heartbeat_send(int(rng.choice([_GCS_HB, _GCS_HB, 2, 18])), 8, 0, 0, 4)
            return fm.take(), True
        if k < 0.45:
            return fm.param_set(sysid), True
        if k < 0.6:
            return (fm.lpn(sysid) if rng.random() < 0.5 else fm.cov(sysid)), True
        return fm.other(sysid), True

    def _retire(self) -> None:
        comp = self.rig.node.comp
        self.visited.update(b for _, _, b in comp.transitions)
        self.tally["flight_transitions"] += len(comp.transitions)
        self.tally["forwarded_to_radio"] += comp.forwarded_to_radio
        self.tally["forwarded_to_vehicle"] += comp.forwarded_to_vehicle

    def new_robot(self) -> None:
        """A fresh robot and autopilot, through the valid handshake (discover ... take off, COVER)."""
        from firmware import flight as FL

        if self.rig is not None:
            self._retire()
        rig = self.rig = _CompanionRig(int(self.rng.integers(0, 2**31)))
        self.rig_batch, self.t_us = self.batch, 0
        for _ in range(3000):
            rig.node.vehicle_in(self.t_us, rig.autopilot_bytes())
            rig.fly(self.t_us)
            self.t_us += rig.node.period_us
            if rig.node.comp.state == FL.FS_COVER:
                break
        rig.take_outputs()
        self.before = rig.node.params.values.copy()
        self.vmax_hi = rig.node.params.get("CTL_VMAX")

    def tick(self, data: bytes, k: int) -> None:
        """The autopilot's stream of this tick, the fuzzed datagram, the node's tick."""
        rep, rig, batch, t_us = self.rep, self.rig, self.batch, self.t_us
        node = rig.node
        ap = rig.autopilot_bytes()
        self.to_radio.update(fr.raw for fr in self.oracle.feed(ap) if _may_reach_radio(fr))
        rep.feed(batch, node.vehicle_in, t_us, ap, 0)
        rep.datagrams -= 1  # the valid stream is not counted as fuzz
        frames = self.oracle.feed(data)
        if self.vehicle:
            self.to_radio.update(fr.raw for fr in frames if _may_reach_radio(fr))
        else:
            self.to_vehicle.update(fr.raw for fr in frames if _may_reach_vehicle(fr))
            self.frames_in += frames
        rep.feed(batch, node.vehicle_in if self.vehicle else node.radio_in, t_us, data, k)
        try:
            rig.fly(t_us)
        except Exception:
            rep.exceptions += 1
            if len(rep.first) < 5:
                rep.first.append(f"batch {batch} tick: {traceback.format_exc(limit=3)}")
        ux, uy = node.setpoint.tolist()
        vmax = node.params.get("CTL_VMAX")  # a legitimate PARAM_SET may change it
        self.vmax_hi = max(self.vmax_hi, vmax)
        if not (math.isfinite(ux) and math.isfinite(uy) and math.hypot(ux, uy) <= vmax * (1 + 1e-5)):
            rep.fail(batch, f"setpoint {ux}, {uy} (CTL_VMAX {vmax})")
        self.t_us += node.period_us

    def end_batch(self) -> None:
        """What the companion sent, its own position, flight inputs, table and parameters."""
        from firmware.companion import POS_LIMIT_M

        rep, batch, node = self.rep, self.batch, self.rig.node
        radio_out, vehicle_out = self.rig.take_outputs()
        _check_companion_out(rep, batch, radio_out, self.to_radio, self.vmax_hi, "radio")
        _check_companion_out(rep, batch, vehicle_out, self.to_vehicle, self.vmax_hi, "vehicle")
        self.vmax_hi = node.params.get("CTL_VMAX")
        self.to_radio.clear()
        self.to_vehicle.clear()
        z = node.z.tolist()
        if not all(math.isfinite(v) and abs(v) < POS_LIMIT_M for v in z):
            rep.fail(batch, f"own position {z}")
        ff = node.comp.ff
        if not (np.all(np.isfinite(ff)) and np.all(np.abs(ff) < _LIMIT)):
            rep.fail(batch, "a flight-manager input is non-finite or absurd")
        if not np.all(np.isfinite(node.intr[: node.n_intr])):
            rep.fail(batch, "a non-finite detection was kept")
        _check_node(rep, batch, node, {fr.sysid for fr in self.frames_in if fr.msgid == _LPN} - {0, 255, OWN})
        allowed = _addressed_sets(self.frames_in, (0, _COMPANION))
        now_vals = node.params.values
        for i in np.flatnonzero(now_vals != self.before).tolist():
            if PARAMS[i].name not in allowed:
                rep.fail(batch, f"{PARAMS[i].name} changed without a well-formed PARAM_SET for it")
        self.before = now_vals.copy()
        self.frames_in = []
        rep.mark_rss(batch)
        self.batch += 1

    def finish(self) -> None:
        from firmware import flight as FL

        if self.rig is not None:
            self._retire()
        rep = self.rep
        rep.extra = {**self.tally, "flight_states": sorted(FL.STATE_NAMES[v] for v in self.visited),
                     "robots": 1 + max(0, self.batch - 1) // _RESTART_BATCHES}  # fmt: skip
        if math.isnan(rep.rss_start_mib):
            rep.rss_start_mib = _rss_mib()
        rep.rss_end_mib = _rss_mib()


def _run_companion_target(rep: Report, n_frames: int, rng: np.random.Generator) -> None:
    """COV_VEHICLE 1 through the flight manager and the routing (see the module docstring)."""
    run = _CompanionFuzz(rep, rng)
    gen = _datagrams(rng, run.make, n_frames)
    in_batch = 0
    while True:
        if run.rig is None or run.batch - run.rig_batch >= _RESTART_BATCHES:
            run.new_robot()
        run.vehicle = rng.random() < 0.6
        try:
            data, k = next(gen)
        except StopIteration:
            break
        run.tick(data, k)
        in_batch += k
        if in_batch >= BATCH:
            in_batch = 0
            run.end_batch()
    run.finish()


def run_fuzz(frames: int, seed: int, targets: tuple[str, ...] = TARGETS,
             progress: Callable[[Report], None] | None = None) -> list[Report]:  # fmt: skip
    """Fuzz each target with ``frames`` frames; the reports, one per target."""
    out = []
    seeds = np.random.SeedSequence(seed).spawn(len(TARGETS))
    for name in targets:
        rng = np.random.default_rng(seeds[TARGETS.index(name)])
        rep = Report(name)
        t0 = time.perf_counter()
        if name == "gcs":
            _run_gcs_target(rep, frames, rng)
        elif name == "companion":
            _run_companion_target(rep, frames, rng)
        else:
            _run_node_target(rep, frames, rng, signed=name.endswith("signed"), vehicle=name.startswith("vehicle"),
                             params_only=name == "params")  # fmt: skip
        rep.wall_s = time.perf_counter() - t0
        out.append(rep)
        if progress is not None:
            progress(rep)
    return out


def format_report(r: Report) -> str:
    grow = r.rss_end_mib - r.rss_start_mib
    line = (f"{r.target:15s} {r.frames:>9d} frames {r.datagrams:>8d} datagrams  exceptions {r.exceptions}  "
            f"violations {r.violations}  slowest datagram {r.slowest_us:.0f} us wall, {r.slowest_cpu_us:.0f} us CPU  "
            f"RSS {r.rss_start_mib:.0f} -> {r.rss_end_mib:.0f} MiB ({grow:+.1f})  {r.wall_s:.0f} s")  # fmt: skip
    extra = [f"    {k}: {', '.join(v) if isinstance(v, list) else v}" for k, v in r.extra.items()]
    return "\n".join([line, *extra, *("    " + f for f in r.first)])
