"""Real-time SITL: the lockstep world on the wall clock, robots on real UDP sockets.

One thread runs the world: vehicles (eq. (1)) and intruders at the firmware's base
rate, an autopilot-like vehicle link per robot (LOCAL_POSITION_NED and
COVERAGE_DETECTION out, SET_POSITION_TARGET_LOCAL_NED in), and a radio hub that
forwards real datagrams between robots and to the ground station through the
scenario's link models (the lockstep :class:`~sitl.sim.network.RadioNetwork`, timed in
wall-clock microseconds since the start). The robots are either
:class:`~firmware.runtime.FirmwareRuntime` instances stepped by the same thread
(in-process endpoints, still on their own sockets) or ``swarmcov firmware``
processes, one per robot, started and stopped here.

Public ports (PX4 multi-vehicle convention, all shifted by ``port_offset``): the hub
sends every robot's frames, after the robot-to-ground links, to UDP 14550, where a
ground station (QGroundControl, MAVSDK, ``swarmcov gcs``) listens; robot ``i``
(0-based, sysid i + 1) is also mirrored, without a link model, to its API port
14540 + i (14550 is skipped: robot 10 is on 14551). What a client sends back to
those ports reaches the robots (from 14550 through the ground-to-robot links, as a
broadcast; from an API port to that robot alone). The hub's own sockets are
ephemeral, so a client can bind the public ports and two swarms with different
offsets never meet.

With signing (the scenario's ``[signing]`` or ``RunOptions.signing``) every party
signs and verifies with the wall clock as its timestamp source: each firmware on
its radio (link id = sysid) and its vehicle link (``COMPANION_LINK_ID``), each
simulated autopilot (``AUTOPILOT_LINK_ID``) and the ground station inside the world
(``GCS_LINK_ID``). The hub is the radio medium: it forwards bytes and neither signs
nor checks, so what a client sends to 14550 or an API port reaches the robots as it
was sent, and the robots reject what is not signed with the swarm's key.

Faults (sitl/sim/faults.py) are applied on the wall clock as lockstep applies them: the
hub is the radio medium (a dead, not yet booted or radio-silent robot's datagrams are
dropped; nothing reaches a dead robot), the vehicle end withholds the own position
(``gps``; a simulated autopilot's own GPS fault) and the camera's detections
(``detect``), a simulated autopilot goes silent (``autopilot``), the ground station's
link is down (``gcs``: neither the world's station nor port 14550 hears the swarm, and
E(t) is not sampled). A dead or not yet booted robot's vehicle neither moves nor talks;
its firmware does not tick: in-process its runtime is not stepped (a late one starts
at its join time), and a ``swarmcov firmware`` process gets its ``death`` and ``join``
as ``--fault`` specs whose clock starts at the SIGUSR1 this world sends at time zero.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from firmware.node import DET_SLOTS
from firmware.node import Mission as FirmwareMission
from firmware.runtime import FirmwareRuntime, LoopStats, monotonic_us
from groundstation.station import wall_epoch_us
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import FrameReader, endpoint, wire_index
from protocol.signing import AUTOPILOT_LINK_ID, GCS_LINK_ID, SigningConfig
from protocol.transport import open_link

from .autopilot import SimAutopilot
from .faults import FaultPlan
from .network import GCS
from .scenario import Scenario
from .trajectories import ScenarioError
from .world import RunOptions, RunResult, SampleLog, World

GCS_PORT = 14550
API_PORT = 14540
LOCALHOST = "127.0.0.1"
SETPOINT_TIMEOUT_US = 500_000  # a vehicle whose setpoint stream stops this long holds still (offboard loss)
STARTUP_TIMEOUT_S = 90.0  # firmware processes must stream setpoints within this

_SPT = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
_SPT_VX = wire_index(mavlink.MAVLink_set_position_target_local_ned_message, "vx")  # north
_SPT_VY = wire_index(mavlink.MAVLink_set_position_target_local_ned_message, "vy")  # east
_SPT_MASK = wire_index(mavlink.MAVLink_set_position_target_local_ned_message, "type_mask")
_SPT_FRAME = wire_index(mavlink.MAVLink_set_position_target_local_ned_message, "coordinate_frame")
_SPT_TSYS = wire_index(mavlink.MAVLink_set_position_target_local_ned_message, "target_system")
_VEL_IGNORED = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE)


class RealtimeError(RuntimeError):
    """The real-time run could not start or a firmware failed; the message says which."""


def api_port(index: int, offset: int = 0) -> int:
    """API port of robot ``index`` (0-based): 14540 + index, skipping the ground station's 14550."""
    p = API_PORT + index
    return (p + 1 if p >= GCS_PORT else p) + offset


def gcs_port(offset: int = 0) -> int:
    return GCS_PORT + offset


@dataclass
class RealtimeOptions:
    processes: bool = False
    port_offset: int = 0
    record_dir: pathlib.Path | None = None  # one recording per robot: robot-N.swcrec
    startup_timeout_s: float = STARTUP_TIMEOUT_S
    extra: dict = field(default_factory=dict)


def _udp(bind_host: str = LOCALHOST) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((bind_host, 0))
    s.setblocking(False)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    return s


def _drain(sock: socket.socket) -> list[tuple[bytes, tuple]]:
    out = []
    while True:
        try:
            out.append(sock.recvfrom(65535))
        except (BlockingIOError, InterruptedError):
            return out
        except OSError:  # ICMP errors of an earlier send (nobody listening): ignore
            continue


def _send(sock: socket.socket, data: bytes, addr: tuple | None) -> None:
    if addr is None:
        return
    try:
        sock.sendto(data, addr)
    except OSError:  # nobody listening, buffer full: a radio drops it too
        pass


class _Vehicle:
    """The autopilot end of one robot's vehicle link."""

    def __init__(self, sysid: int, signing: SigningConfig | None = None,
                 autopilot: Callable[[Callable[[bytes], None]], SimAutopilot | None] | None = None) -> None:  # fmt: skip
        self.sysid = sysid
        self.sock = _udp()
        self.port = self.sock.getsockname()[1]
        self.addr: tuple | None = None  # the firmware's address, learnt from its first frame
        self._out: list[bytes] = []
        self.datagrams = 0  # datagrams heard from the firmware
        # A simulated autopilot (sitl/sim/autopilot.py) replaces the direct vehicle: it gets the
        # firmware's bytes and flies; the camera's COVERAGE_DETECTION still comes from here.
        self.sim = None if autopilot is None else autopilot(self._out.append)
        self.ap = endpoint(sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, self._out.append)
        self.cam = endpoint(sysid, mavlink.MAV_COMP_ID_CAMERA, self._out.append)
        self.verifier = None
        self.sign(signing)
        self.u = np.zeros(2)
        self.t_setpoint_us = -(2**62)
        self.setpoints = 0
        self.refused = 0  # setpoints that were not velocity-only in MAV_FRAME_LOCAL_NED
        self.powered = True  # False: dead or not yet booted (faults): deaf, mute and still

    def sign(self, signing: SigningConfig | None) -> None:
        """Sign and verify with ``signing`` from now on (its epoch: the world's time 0)."""
        self.signing = signing
        self._signers = []
        if signing is None:
            self.reader = FrameReader(wanted=(_SPT,))
            return
        if self.verifier is None:  # stream state and counters carry over a re-based clock
            self.verifier = signing.verifier()
        self.reader = FrameReader(wanted=(_SPT,), verifier=self.verifier)
        self._signers = [signing.attach(self.ap), signing.attach(self.cam)]

    def sign_all(self, signing: SigningConfig | None) -> None:
        """Re-base this end and its simulated autopilot on ``signing``."""
        self.sign(signing)
        if self.sim is not None:
            self.sim.sign(signing)

    def receive(self, t_us: int) -> None:
        now = None if self.signing is None else self.signing.timestamp(t_us)
        for data, addr in _drain(self.sock):
            self.addr = addr
            self.datagrams += 1
            if not self.powered:
                continue
            if self.sim is not None:
                self.sim.receive(t_us, data)
                continue
            for fr in self.reader.feed(data, now):
                f = fr.fields
                if f is None or fr.sysid != self.sysid or f[_SPT_TSYS] not in (0, self.sysid):
                    continue
                if f[_SPT_FRAME] != mavlink.MAV_FRAME_LOCAL_NED or f[_SPT_MASK] & _VEL_IGNORED:
                    self.refused += 1
                    continue
                self.u[0] = f[_SPT_VY]  # east -> plane x
                self.u[1] = f[_SPT_VX]  # north -> plane y
                self.t_setpoint_us = t_us
                self.setpoints += 1
        if self.sim is not None:
            self.flush()

    def flush(self) -> None:
        """Send what the simulated autopilot (and camera) queued."""
        if self._out:
            _send(self.sock, b"".join(self._out), self.addr)
            self._out.clear()

    def command(self, t_us: int) -> np.ndarray:
        return self.u if t_us - self.t_setpoint_us <= SETPOINT_TIMEOUT_US else np.zeros(2)

    def send_sensors(self, t_us: int, z: np.ndarray, u: np.ndarray, det: np.ndarray, gps: bool = True,
                     camera: bool = True) -> None:  # fmt: skip
        """The own position (an ideal vehicle; not while ``gps`` is lost) and the camera's
        detections (not while ``camera`` is down) to the firmware."""
        ms = (t_us // 1000) & 0xFFFFFFFF
        for s in self._signers:
            s.at(t_us)
        if self.sim is None and gps:
            self.ap.local_position_ned_send(ms, float(z[1]), float(z[0]), 0.0, float(u[1]), float(u[0]), 0.0)
        if camera:
            m = min(len(det), DET_SLOTS)
            xs = [0.0] * DET_SLOTS
            ys = [0.0] * DET_SLOTS
            for i in range(m):
                xs[i], ys[i] = float(det[i, 0]), float(det[i, 1])
            self.cam.coverage_detection_send(t_us, xs, ys, m)
        if not self._out:
            return
        _send(self.sock, b"".join(self._out), self.addr)
        self._out.clear()


class RealtimeSwarm:
    """A scenario on the wall clock. :meth:`run` blocks for the duration and cleans up."""

    def __init__(self, sc: Scenario, opt: RunOptions | None = None, rt: RealtimeOptions | None = None) -> None:
        self.opt = opt or RunOptions()
        self.rt = rt or RealtimeOptions()
        # The lockstep world: the same vehicles, intruders, noise streams, link models and
        # ground station (signing on the wall clock); the robots are on sockets.
        self.world = World(sc, self.opt, wall_clock=True)
        self.sc = sc
        n = self.n = self.world.n
        # The scenario's and the run's faults, checked as lockstep checks them (None: no fault).
        self.faults: FaultPlan | None = self.world._fault_plan(self.opt)
        self.world.faults = self.faults
        self.params = {k: float(v) for k, v in self.world.params.items()}
        self.mission: FirmwareMission = self.world.mission
        self.signing = self.world.signing
        off = self.rt.port_offset
        if off < 0 or max(api_port(n - 1, off), gcs_port(off)) > 65535:
            raise ScenarioError(f"port offset {off} puts ports outside 1..65535")
        self.gcs_addr = (LOCALHOST, gcs_port(off))
        self.api_addrs = [(LOCALHOST, api_port(i, off)) for i in range(n)]
        self.runtimes: list[FirmwareRuntime] = []
        self.procs: list[subprocess.Popen] = []
        self._zero_procs: list[subprocess.Popen] = []  # firmware processes with faults: SIGUSR1 at t = 0
        self.loop_stats: dict[int, dict] = {}
        self.world_stats = LoopStats()
        self._socks: list[socket.socket] = []

    # ---------------------------------------------------------------- set-up
    def _open(self) -> None:
        n = self.n
        w = self.world
        self.vehicles = [_Vehicle(i + 1, w.signing_for(AUTOPILOT_LINK_ID),
                                  None if w.autopilots[i] == "ideal" else partial(w.make_autopilot, i))
                         for i in range(n)]  # fmt: skip
        self.radio = [_udp() for _ in range(n)]  # robot i's radio link ends here
        self.radio_addr: list[tuple | None] = [None] * n
        self.api = [_udp() for _ in range(n)]  # mirrors robot i to its API port
        self.gcs_sock = _udp()  # sends to 14550, hears the ground station's replies
        self._socks = [v.sock for v in self.vehicles] + self.radio + self.api + [self.gcs_sock]
        self.sel = selectors.DefaultSelector()
        for i in range(n):
            self.sel.register(self.radio[i], selectors.EVENT_READ, ("radio", i))
            self.sel.register(self.api[i], selectors.EVENT_READ, ("api", i))
            self.sel.register(self.vehicles[i].sock, selectors.EVENT_READ, ("vehicle", i))
        self.sel.register(self.gcs_sock, selectors.EVENT_READ, ("gcs", -1))

    def _record_path(self, i: int) -> pathlib.Path | None:
        d = self.rt.record_dir
        if d is None:
            return None
        d.mkdir(parents=True, exist_ok=True)
        return d / f"robot-{i + 1}.swcrec"

    def _start_inprocess(self) -> None:
        for i in range(self.n):
            veh = open_link(f"udpout:{LOCALHOST}:{self.vehicles[i].port}")
            rad = open_link(f"udpout:{LOCALHOST}:{self.radio[i].getsockname()[1]}")
            self.runtimes.append(FirmwareRuntime(i + 1, self.mission, veh, rad, self.world.node_params(i),
                                                 record=self._record_path(i),
                                                 signing=self.world.signing_for(i + 1)))  # fmt: skip

    def _start_processes(self, duration_s: float) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix="swarmcov-rt-")
        tmp = pathlib.Path(self._tmp.name)
        pfile = tmp / "params.json"
        pfile.write_text(json.dumps(self.params))
        mfile = tmp / "mission.json"
        m = self.mission
        mfile.write_text(json.dumps({"domain": np.asarray(m.domain).tolist(), "amp": m.amp, "sigma": m.sigma,
                                     "base": m.base, "origin": list(m.origin)}))  # fmt: skip
        sig_args: list[str] = []
        if self.signing is not None:  # the key in a file only this user reads, never on a command line
            sfile = tmp / "signing.toml"
            sfile.touch(mode=0o600)
            sfile.write_text(signing_toml(self.signing))
            sig_args = ["--signing-key-file", str(sfile)]
        # A firmware never outlives its bound, even if this process is killed outright.
        bound = self.rt.startup_timeout_s + duration_s + 10.0
        for i in range(self.n):
            argv = [sys.executable, "-m", "sitl.app.cli", "firmware", "--sysid", str(i + 1),
                    "--vehicle", f"udpout:{LOCALHOST}:{self.vehicles[i].port}",
                    "--radio", f"udpout:{LOCALHOST}:{self.radio[i].getsockname()[1]}",
                    "--params", str(pfile), "--mission", str(mfile), "--duration", f"{bound:g}",
                    "--stats", "--param", f"COV_VEHICLE={self.world.node_params(i)['COV_VEHICLE']:g}",
                    *sig_args]  # fmt: skip
            rec = self._record_path(i)
            if rec is not None:
                argv += ["--record", str(rec)]
            own = [] if self.faults is None else self.faults.of_robot(i, ("death", "join"))
            for f in own:  # its own life: it boots and dies on the clock this world starts (SIGUSR1)
                argv += ["--fault", f.spec()]
            if own:
                argv += ["--fault-clock", "signal"]
                # SIGUSR1 stays blocked (pending) in the child until its handler is installed.
                old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGUSR1})
            try:
                self.procs.append(subprocess.Popen(argv, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                                   start_new_session=True))  # fmt: skip
            finally:
                if own:
                    signal.pthread_sigmask(signal.SIG_SETMASK, old)
            if own:
                self._zero_procs.append(self.procs[-1])
        # Wait until every firmware streams setpoints (to a simulated autopilot: sends anything):
        # its loop is running.
        t_end = time.monotonic() + self.rt.startup_timeout_s

        late = set() if self.faults is None else {i for i in range(self.n) if self.faults.boot_us(i) > 0}

        def started(v: _Vehicle) -> bool:  # a robot that joins later is silent until then
            return v.sysid - 1 in late or (v.setpoints > 0 if v.sim is None else v.datagrams > 0)

        while not all(started(v) for v in self.vehicles):
            self._check_procs()
            if time.monotonic() > t_end:
                missing = [v.sysid for v in self.vehicles if not started(v)]
                raise RealtimeError(f"firmware of robots {missing} did not start within "
                                    f"{self.rt.startup_timeout_s:g} s (a machine this busy, or firmware "
                                    "sources changed under the run, so every process compiles its kernels)")  # fmt: skip
            for key, _ in self.sel.select(0.05):
                kind, i = key.data
                if kind == "vehicle":
                    self.vehicles[i].receive(0)
                else:
                    _drain(key.fileobj)  # before the start: nothing is forwarded
        for v in self.vehicles:
            v.setpoints = 0
            v.t_setpoint_us = -(2**62)

    def _check_procs(self) -> None:
        for i, p in enumerate(self.procs):
            code = p.poll()
            if code is not None:
                raise RealtimeError(f"firmware of robot {i + 1} exited with status {code}")

    def _stop_processes(self) -> None:
        procs = [p for p in self.procs if p.poll() is None]
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 5.0
        for p in procs:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait()
        for i, p in enumerate(self.procs):
            out = p.stdout.read() if p.stdout is not None else b""
            if p.stdout is not None:
                p.stdout.close()
            for line in out.decode(errors="replace").splitlines():
                if line.startswith("{"):
                    try:
                        self.loop_stats[i + 1] = json.loads(line)
                    except ValueError:
                        pass

    def _close(self) -> None:
        if self.procs:
            self._stop_processes()
        for r in self.runtimes:
            st = self.loop_stats[r.sysid] = r.stats.as_dict()
            counters = r.signing_counters()
            if counters is not None:
                st["signing"] = counters
            r.close()
        if hasattr(self, "sel"):
            self.sel.close()
        for s in self._socks:
            s.close()
        self._socks = []
        tmp = getattr(self, "_tmp", None)
        if tmp is not None:
            tmp.cleanup()

    # ------------------------------------------------------------------ run
    def run(self, duration_s: float | None = None) -> RunResult:
        world = self.world
        duration_s = world.duration_s if duration_s is None else duration_s
        if not (duration_s > 0 and math.isfinite(duration_s)):
            raise ScenarioError(f"duration must be a positive number of seconds, got {duration_s}")
        try:
            self._open()
            if self.rt.processes:
                self._start_processes(duration_s)
            else:
                self._start_inprocess()
            return self._loop(duration_s)
        finally:
            self._close()

    def _hub(self, kind: str, i: int, t_us: int) -> None:
        net, fp = self.world.net, self.faults
        net.now_us = t_us
        if kind == "vehicle":
            self.vehicles[i].receive(t_us)
        elif kind == "radio":
            on = fp is None or (fp.alive(i, t_us) and fp.radio_ok(i, t_us))  # its transmitter
            for data, addr in _drain(self.radio[i]):
                self.radio_addr[i] = addr
                if on:
                    _send(self.api[i], data, self.api_addrs[i])  # API port: a direct, perfect link
                    net.transmit(i, data)
        elif kind == "api":
            on = fp is None or fp.alive(i, t_us)  # its receiver
            for data, _ in _drain(self.api[i]):
                if on:
                    _send(self.radio[i], data, self.radio_addr[i])
        else:
            on = fp is None or fp.gcs_ok(t_us)
            for data, _ in _drain(self.gcs_sock):
                if on:
                    net.transmit(GCS, data)

    def _deliver(self, t_us: int) -> None:
        fp = self.faults
        for dst, datagrams in self.world.net.due(t_us).items():
            if dst == GCS:
                if fp is not None and not fp.gcs_ok(t_us):
                    continue  # the ground station's link is down
                for d in datagrams:
                    self.world.gcs.receive(t_us, d)
                    _send(self.gcs_sock, d, self.gcs_addr)
            elif fp is None or fp.alive(dst, t_us):
                for d in datagrams:
                    _send(self.radio[dst], d, self.radio_addr[dst])

    def _apply_faults(self, t_us: int) -> None:
        """Each robot's vehicle end at world time ``t_us``: powered (alive), its simulated
        autopilot's own faults (silent, no GPS)."""
        fp = self.faults
        for i, v in enumerate(self.vehicles):
            if not fp.touches_robot(i):
                continue
            v.powered = fp.alive(i, t_us)
            if v.sim is not None:
                v.sim.set_fault("silent", not fp.autopilot_ok(i, t_us))
                v.sim.set_fault("gps", not fp.gps_ok(i, t_us))

    def _loop(self, duration_s: float) -> RunResult:
        """Serve the sockets and the firmware deadlines between world ticks; tick the world on
        time (sample, sensors out, integrate, as lockstep does)."""
        world, period = self.world, self.world.period_us
        n_ticks = round(duration_s * 1e6 / period)
        rec = SampleLog(n_ticks // world.sample_div + 1, self.n, len(world.sc.intruders))
        z = world.z
        t0 = self._begin()
        wall0 = time.perf_counter()
        k = 0
        check_at = 0
        while k <= n_ticks:
            now = self._serve_until(k * period, t0)
            if now < k * period:
                continue
            late = now - k * period
            ws = self.world_stats
            if late > period:
                ws.slips += 1
            ws.max_late_us = max(ws.max_late_us, late)
            ws.ticks += 1
            t_us = k * period
            t_s = t_us * 1e-6
            intr = world.intruders_at(t_s)
            fp = self.faults
            if fp is not None:
                self._apply_faults(t_us)
            if k % world.sample_div == 0 and (fp is None or fp.gcs_ok(t_us)):
                live = z if fp is None else z[fp.alive_mask(t_us)]  # E over the live robots
                rec.add(t_s, world.gcs.sample(t_s, live, intr), z, intr)
            if k == n_ticks:
                break
            z = self._world_tick(t_us, z, intr)
            k += 1
            if self.procs and k >= check_at:
                self._check_procs()
                check_at = k + 10
        wall = time.perf_counter() - wall0
        world.z = z
        world.gcs.close()
        return RunResult(
            scenario=world.sc.name, controller=world.controller, seed=world.seed, duration_s=n_ticks * world.dt,
            **rec.series(), wall_s=wall, link=world.gcs.link_summary(),
            nodes=[r.node for r in self.runtimes], signing=world.gcs.signing_summary(),
            flight=world.gcs.flight_summary(), faults=[] if self.faults is None else self.faults.faults,
        )  # fmt: skip

    def _begin(self) -> int:
        """Start the clock: the ground station's tlog epoch and the world's signing from the
        wall clock now, the in-process firmware loops. Returns t0 (monotonic us)."""
        world = self.world
        t0 = monotonic_us()
        if not world.tlog_zero_time:  # tlog: Unix time of t = 0, as MAVProxy stamps its own
            world.gcs.tlog_epoch_us = wall_epoch_us(0)
        if self.signing is not None:  # the world's parties: signing timestamps from the wall clock at t0
            world.gcs.signing = world.signing_for(GCS_LINK_ID)
            for v in self.vehicles:
                v.sign_all(world.signing_for(AUTOPILOT_LINK_ID))
        fp = self.faults
        # In-process firmware: a late robot's runtime starts at its join time, a dead one's
        # stops at its death (both in µs of world time).
        self._dies = [2**62 if fp is None or fp.death_us(i) is None else fp.death_us(i) for i in range(self.n)]
        for r in self.runtimes:
            r.start(t0 + (0 if fp is None else fp.boot_us(r.sysid - 1)))
        for p in self._zero_procs:  # the firmware processes' fault clock starts now
            try:
                os.kill(p.pid, signal.SIGUSR1)
            except ProcessLookupError:
                pass
        self._sims = [i for i, v in enumerate(self.vehicles) if v.sim is not None]
        return t0

    def _serve_until(self, tick_us: int, t0: int) -> int:
        """Wait for the next of: the world tick at ``tick_us``, a delivery due, a firmware
        deadline, or a datagram; serve what is ready. Returns the time now (us since t0)."""
        net = self.world.net
        now = monotonic_us() - t0
        nxt = tick_us
        t_net = net.next_due_us()
        if t_net is not None:
            nxt = min(nxt, t_net)
        dies = self._dies
        for r in self.runtimes:
            if r.deadline_us - t0 < dies[r.sysid - 1]:
                nxt = min(nxt, r.deadline_us - t0)
        wait = nxt - now
        for key, _ in self.sel.select(max(wait, 0) * 1e-6 if wait > 0 else 0):
            kind, i = key.data
            self._hub(kind, i, monotonic_us() - t0)
        now = monotonic_us() - t0
        self._deliver(now)
        for r in self.runtimes:
            if r.deadline_us - t0 <= now and r.deadline_us - t0 < dies[r.sysid - 1]:
                r.step()
        return now

    def _world_tick(self, t_us: int, z: np.ndarray, intr: np.ndarray) -> np.ndarray:
        """Sensors out to every vehicle link, then the vehicles move (eq. (1), or a simulated
        autopilot's own flight). Returns the new positions."""
        world, n = self.world, self.n
        zm = z + world.rng_pos.normal(0.0, world.noise_m, z.shape) if world.noise_m > 0 else z
        if world.detect_noise_m > 0:  # every robot's detector has its own noise, as in lockstep
            det = intr + world.rng_det.normal(0.0, world.detect_noise_m, (n, *intr.shape))
        else:
            det = (intr,) * n
        u = np.empty((n, 2))
        fp = self.faults
        for i, v in enumerate(self.vehicles):
            u[i] = v.command(t_us) if v.sim is None and v.powered else 0.0
            if not v.powered:  # dead or not booted: its vehicle says nothing
                continue
            if fp is None:
                v.send_sensors(t_us, zm[i], u[i], det[i])
            else:
                v.send_sensors(t_us, zm[i], u[i], det[i], fp.gps_ok(i, t_us), fp.detect_ok(i, t_us))
        sp = np.hypot(u[:, 0], u[:, 1])
        over = sp > world.vmax
        if over.any():
            u[over] *= (world.vmax / sp[over])[:, None]
        dist = world.disturbance()
        z = z + (u + dist) * world.dt  # eq. (1)
        if self._sims:  # simulated autopilots fly themselves (and send their telemetry)
            per_robot = dist.ndim == 2
            for i in self._sims:
                v = self.vehicles[i]
                if not v.powered:  # dead or not booted: the autopilot and airframe stand still
                    v._out.clear()
                    continue
                v.sim.step(t_us, world.dt, dist[i] if per_robot else dist)
                z[i] = v.sim.xy
                v.flush()
        world.net.positions = z
        return z

    def realtime_summary(self) -> dict:
        return {
            "mode": "processes" if self.rt.processes else "in-process",
            "ports": {"gcs": self.gcs_addr[1], "api": {str(i + 1): a[1] for i, a in enumerate(self.api_addrs)}},
            "world_loop": self.world_stats.as_dict(),
            "firmware_loops": {str(k): v for k, v in sorted(self.loop_stats.items())},
            "setpoints_refused": sum(v.refused + (v.sim.refused if v.sim is not None else 0) for v in self.vehicles)
            if hasattr(self, "vehicles") else 0,
            "signing": self.signing_summary(),
        }

    def signing_summary(self) -> dict | None:
        """Every verifier's counters: the ground station in the world, each simulated autopilot,
        and each firmware's radio and vehicle links (from ``--stats`` for processes)."""
        if self.signing is None:
            return None
        robots = {str(k): v["signing"] for k, v in sorted(self.loop_stats.items()) if v.get("signing")}
        vehicles = {str(v.sysid): v.verifier.counters() for v in getattr(self, "vehicles", ())}
        return {"gcs": self.world.gcs.signing_summary(), "autopilots": vehicles, "firmware": robots}


def signing_toml(cfg: SigningConfig) -> str:
    """A ``[signing]`` table (as in a scenario) for ``swarmcov firmware --signing-key-file``."""
    names = sorted(mavlink.mavlink_map[m].msgname for m in cfg.allow_unsigned)
    allow = ", ".join(json.dumps(n) for n in names)
    return f'[signing]\nkey = "{cfg.key.hex()}"\nwindow_s = {cfg.window_s!r}\nallow_unsigned = [{allow}]\n'
