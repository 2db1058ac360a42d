"""Lockstep SITL: one simulated clock for physics, firmware and radio.

Each base tick (the firmware's control period, 10 ms by default):

1. deliver every frame due at or before the tick (event queue, ordered by
   delivery time, then by send order);
2. hand each robot its sensor readings (noisy own position, noisy intruder
   detections) on the vehicle interface;
3. run each firmware's task table (control step, broadcasts);
4. integrate the vehicles (single integrator, eq. 1, speed limit, disturbance)
   and move the intruders;
5. at the ground station's sample rate, record truth and E_true.

Every random stream is a child of one seed (numpy SeedSequence), so a run is a
pure function of (scenario, controller, seed, options).
"""

from __future__ import annotations

import math
import pathlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from firmware.control import MODE_NAMES
from firmware.node import FirmwareNode
from firmware.node import Mission as FirmwareMission
from firmware.params import ParamError, ParamTable
from firmware.record import RecordingNode
from groundstation.station import SITL_EPOCH_US, GroundStation
from groundstation.station import Mission as GcsMission
from protocol.link import LinkModel
from protocol.signing import AUTOPILOT_LINK_ID, GCS_LINK_ID, SigningConfig, SigningError

from .autopilot import SimAutopilot
from .network import GCS, RadioNetwork, RadioSerializer, build_network
from .scenario import Scenario
from .world import ScenarioError

__all__ = ["GCS", "RadioNetwork", "RadioSerializer", "RunOptions", "RunResult", "Simulation", "World",
           "build_network"]  # fmt: skip


@dataclass
class RunOptions:
    """Everything about a run that is not the scenario itself."""

    controller: str | None = None  # default: the scenario's
    duration_s: float | None = None
    seed: int | None = None
    out_dir: pathlib.Path | None = None
    noise_m: float | None = None
    detect_noise_m: float | None = None
    disturbance_mps: float | None = None
    params: dict[str, float] = field(default_factory=dict)
    # Link settings for every link, over the scenario's [links] (the CLI's --loss, --latency ...).
    links: dict[str, object] = field(default_factory=dict)
    # Replaces the scenario's link models (partitions still apply): (src, dst, rng) -> model.
    link_factory: Callable[[int, int, np.random.Generator], LinkModel] | None = None
    # MAVLink 2 signing on every link, over the scenario's [signing]: a SigningConfig,
    # or a key as text (64 hex digits or a passphrase; the CLI's --signing-key).
    signing: SigningConfig | str | None = None
    # Record every robot's inputs and outputs to DIR/robot-N.swcrec (``swarmcov replay``).
    record_dir: pathlib.Path | None = None
    # tlog timestamps from 0 instead of Unix-epoch µs (the CLI's --tlog-zero-time).
    tlog_zero_time: bool = False


def _discard(data: bytes) -> None:
    """A vehicle link nobody listens to (lockstep moves the vehicle from ``setpoint``)."""


@dataclass
class RunResult:
    scenario: str
    controller: str
    seed: int
    duration_s: float
    t_s: np.ndarray
    E_true: np.ndarray
    E_reported: np.ndarray
    robot_xy: np.ndarray  # (T, N, 2) at the sample times
    intruder_xy: np.ndarray  # (T, m, 2)
    wall_s: float
    link: dict
    nodes: list[FirmwareNode]
    signing: dict | None = None  # the ground station's verifier counters, when signed
    # Wall seconds per phase of the loop, from timers around each phase: "firmware" (radio_in,
    # sensor hand-over, tick), "network" (queueing and fan-out), "groundstation" (receive,
    # E_true samples, files), "world" (the rest: noise, intruders, vehicles).
    phases_s: dict[str, float] = field(default_factory=dict)
    flight: dict | None = None  # the ground station's flight-state log (GroundStation.flight_summary)

    @property
    def E0(self) -> float:
        return float(self.E_true[0])

    @property
    def realtime_factor(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else math.inf


def _controller_mode(name: str) -> int:
    try:
        return MODE_NAMES.index(name)
    except ValueError:
        raise ScenarioError(f"unknown controller '{name}' (one of: {', '.join(MODE_NAMES)})") from None


class World:
    """A scenario instantiated without its firmware: the run's options resolved, the random
    streams, the radio network, the ground station, vehicles and intruders.

    Lockstep (:class:`Simulation`) adds N in-memory firmware nodes; the real-time swarm
    (:mod:`sitl.realtime`) puts its robots on sockets. ``wall_clock``: the ground station
    signs and verifies on the wall clock (real time), not on the fixed SITL epoch.
    """

    def __init__(self, sc: Scenario, opt: RunOptions | None = None, wall_clock: bool = False) -> None:
        opt = opt or RunOptions()
        self.sc = sc
        self.controller = opt.controller or sc.controller
        self.seed = sc.seed if opt.seed is None else opt.seed
        self.duration_s = sc.duration_s if opt.duration_s is None else opt.duration_s
        if not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            raise ScenarioError(f"duration must be a positive number of seconds, got {self.duration_s}")
        self.noise_m = sc.noise_m if opt.noise_m is None else opt.noise_m
        self.detect_noise_m = sc.detect_noise_m if opt.detect_noise_m is None else opt.detect_noise_m
        self.disturbance_mps = sc.disturbance_mps if opt.disturbance_mps is None else opt.disturbance_mps
        for name, v in (("noise", self.noise_m), ("detect-noise", self.detect_noise_m),
                        ("disturbance", self.disturbance_mps)):  # fmt: skip
            if not (v >= 0 and math.isfinite(v)):
                raise ScenarioError(f"{name} must be a finite number >= 0, got {v}")
        n = len(sc.robots)
        self.n = n
        params = dict(sc.params)
        params.update(opt.params)
        params["CTL_MODE"] = _controller_mode(self.controller)
        params.setdefault("CTL_VMAX", sc.vmax_mps)

        self.params = params
        base_hz = ParamTable(params).get("CTL_RATE_HZ")
        if 1_000_000 % base_hz:
            raise ParamError(f"CTL_RATE_HZ: {base_hz} Hz is not a whole number of microseconds")
        self.base_hz = base_hz
        self.period_us = 1_000_000 // base_hz
        self.dt = self.period_us * 1e-6
        self.vmax = float(params["CTL_VMAX"])

        ss = np.random.SeedSequence(self.seed)
        s_veh, s_det, s_dist, s_link = ss.spawn(4)
        self.rng_pos = np.random.default_rng(s_veh)
        self.rng_det = np.random.default_rng(s_det)
        self.rng_dist = np.random.default_rng(s_dist)
        self.link_overrides = dict(opt.links)
        self.net, self.link_configs = build_network(sc, opt, n, s_link)

        sig = opt.signing if opt.signing is not None else sc.signing
        if isinstance(sig, str):
            try:
                sig = SigningConfig.from_text(sig)
            except SigningError as e:
                raise ScenarioError(str(e)) from None
        # One shared key; each party its own link id (robots their sysid, the ground station 0).
        # Timestamps: the fixed SITL epoch plus simulated time, so signed runs repeat exactly
        # (real time: the wall clock).
        self.signing = sig
        self.wall_clock = wall_clock
        self.mission = FirmwareMission(sc.domain, sc.density.amp, sc.density.sigma, sc.density.base, sc.origin)
        # tlog: Unix-epoch µs from the fixed SITL epoch (real time: the wall clock), or from 0.
        self.tlog_zero_time = opt.tlog_zero_time
        self.gcs = GroundStation(GcsMission(sc.domain, sc.density.amp, sc.density.sigma, sc.density.base),
                                 opt.out_dir, signing=self.signing_for(GCS_LINK_ID),
                                 tlog_epoch_us=0 if opt.tlog_zero_time else SITL_EPOCH_US)  # fmt: skip
        if base_hz % sc.sample_hz:
            raise ScenarioError(f"groundstation.sample_hz={sc.sample_hz} does not divide the base rate {base_hz} Hz")
        self.sample_div = base_hz // sc.sample_hz
        # Robot clocks: boot offset (us) and rate error (ppm) per robot, from their own stream
        # (spawned after the others, so switching clocks on changes no other draw).
        self.clock_offset_us = [0] * n
        self.clock_drift_ppm = [0.0] * n
        if sc.clock_offset_ms > 0 or sc.clock_drift_ppm > 0:
            rng_clk = np.random.default_rng(ss.spawn(1)[0])
            off = rng_clk.uniform(0.0, sc.clock_offset_ms * 1000.0, n)
            drift = rng_clk.uniform(-sc.clock_drift_ppm, sc.clock_drift_ppm, n)
            self.clock_offset_us = [int(round(v)) for v in off]
            self.clock_drift_ppm = [float(v) for v in drift]
        self.z = np.array(sc.robots, dtype=float)
        self.net.positions = self.z  # ranged links see the robots where they start, from t = 0
        self.wind = np.array(sc.wind_mps, dtype=float)
        self._dist_state = np.zeros((n, 2))
        self._autopilot_setup(sc, n)

    # ------------------------------------------------------------ autopilots
    def _autopilot_setup(self, sc: Scenario, n: int) -> None:
        """Each robot's autopilot profile, EKF-origin offset and random stream.

        Drawn from their own seed sequence (spawn key 0xA7), so adding autopilots changes
        no other random draw and "ideal" runs are exactly what they were.
        """
        self.autopilots = list(sc.autopilots) if sc.autopilots else ["ideal"] * n
        self.ekf_offsets = np.zeros((n, 2))
        self._ap_rngs: list[np.random.Generator | None] = [None] * n
        if all(a == "ideal" for a in self.autopilots):
            return
        ss = np.random.SeedSequence(self.seed, spawn_key=(0xA7,))
        s_off, s_ap = ss.spawn(2)
        if sc.ekf_offset_m > 0:  # uniform over the disc of radius ekf_offset_m
            rng = np.random.default_rng(s_off)
            r = sc.ekf_offset_m * np.sqrt(rng.uniform(0.0, 1.0, n))
            a = rng.uniform(0.0, 2.0 * math.pi, n)
            self.ekf_offsets = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
        self._ap_rngs = [np.random.default_rng(s) for s in s_ap.spawn(n)]

    def node_params(self, i: int) -> dict[str, float]:
        """Robot ``i``'s firmware parameters: the run's, with COV_VEHICLE saying what its vehicle
        is (1: a simulated autopilot, the firmware its companion; 0: the ideal vehicle)."""
        return {**self.params, "COV_VEHICLE": 0 if self.autopilots[i] == "ideal" else 1}

    def make_autopilot(self, i: int, send: Callable[[bytes], None]) -> SimAutopilot | None:
        """Robot ``i``'s simulated autopilot sending to ``send`` (None: an ideal vehicle)."""
        prof = self.autopilots[i]
        if prof == "ideal":
            return None
        sc = self.sc
        return SimAutopilot(
            i + 1, prof, send, xy_m=tuple(self.z[i]), mission_origin=sc.origin,
            ekf_offset_m=tuple(self.ekf_offsets[i]), start=sc.start, alt_m=sc.alt_m, vmax_mps=self.vmax,
            rng=self._ap_rngs[i], noise_m=self.noise_m, signing=self.signing_for(AUTOPILOT_LINK_ID),
            tau_s=sc.tau_s, climb_mps=sc.climb_mps, descent_mps=sc.descent_mps,
            params=sc.autopilot_params.get(prof),
        )  # fmt: skip

    def signing_for(self, link_id: int) -> SigningConfig | None:
        """The run's signing configuration for the party with ``link_id`` (None unsigned)."""
        sig = self.signing
        if sig is None:
            return None
        sig = sig.for_link(link_id)
        return sig.on_wall_clock() if self.wall_clock else sig

    def intruders_at(self, t_s: float) -> np.ndarray:
        return np.array([tr.position(t_s) for tr in self.sc.intruders], dtype=float).reshape(-1, 2)

    def disturbance(self) -> np.ndarray:
        """Constant wind plus a first-order Gauss-Markov gust (time constant 1 s), m/s."""
        if self.disturbance_mps == 0.0:
            return self.wind
        a = math.exp(-self.dt / 1.0)
        self._dist_state = a * self._dist_state + math.sqrt(1 - a * a) * self.disturbance_mps * (
            self.rng_dist.standard_normal(self._dist_state.shape)
        )
        return self.wind + self._dist_state


class Simulation(World):
    """A scenario instantiated for lockstep: the world and N firmware nodes on its radio network."""

    def __init__(self, sc: Scenario, opt: RunOptions | None = None) -> None:
        opt = opt or RunOptions()
        super().__init__(sc, opt)
        n, fm, params = self.n, self.mission, self.params
        # Robots with a simulated autopilot talk to it in bytes on their vehicle link: what the
        # node sends collects in veh_out[i] (to the autopilot), what the autopilot sends in ap_out[i].
        self.veh_out: list[list[bytes]] = [[] for _ in range(n)]
        self.ap_out: list[list[bytes]] = [[] for _ in range(n)]
        self.aps = [self.make_autopilot(i, self.ap_out[i].append) for i in range(n)]
        vouts = [_discard if ap is None else self.veh_out[i].append for i, ap in enumerate(self.aps)]
        if opt.record_dir is not None:
            opt.record_dir.mkdir(parents=True, exist_ok=True)
            meta = {"scenario": sc.name, "seed": self.seed}
            # The setpoint stream is recorded and replayed too; a signed recording holds the
            # signing parameters and a key fingerprint, never the key.
            self.nodes = [RecordingNode(opt.record_dir / f"robot-{i + 1}.swcrec", i + 1, fm, self.net.sender(i),
                                        self.node_params(i), boot_us=self.clock_offset_us[i], vehicle_out=vouts[i], meta=meta,
                                        signing=self.signing_for(i + 1))
                          for i in range(n)]  # fmt: skip
        else:
            self.nodes = [FirmwareNode(i + 1, fm, self.net.sender(i), self.node_params(i),
                                       boot_us=self.clock_offset_us[i],
                                       signing=self.signing_for(i + 1),
                                       vehicle_out=None if self.aps[i] is None else vouts[i])
                          for i in range(n)]  # fmt: skip
        assert self.nodes[0].period_us == self.period_us

    def run(self, progress: Callable[[float], None] | None = None) -> RunResult:
        n, nodes, net, gcs = self.n, self.nodes, self.net, self.gcs
        n_ticks = int(round(self.duration_s / self.dt))
        m = len(self.sc.intruders)
        T = n_ticks // self.sample_div + 1
        robot_xy = np.zeros((T, n, 2))
        intr_xy = np.zeros((T, m, 2))
        ts = np.zeros(T)
        Et = np.zeros(T)
        Er = np.zeros(T)
        z = self.z
        vmax = self.vmax
        clocks = any(self.clock_offset_us) or any(self.clock_drift_ppm)
        offs, drifts = self.clock_offset_us, self.clock_drift_ppm

        def local(i: int, t: int) -> int:
            """Robot i's clock (us) at world time t: boot offset plus a rate error in ppm."""
            return offs[i] + t + int(round(t * drifts[i] * 1e-6))

        aps_any = any(ap is not None for ap in self.aps)
        clock = time.perf_counter_ns
        ns_net = ns_gcs = ns_rx = ns_fw = 0  # phase timers (the network's transmit time counts itself)
        tx0 = net.transmit_ns
        wall0 = time.perf_counter()
        k_sample = 0
        for k in range(n_ticks + 1):
            t_us = k * self.period_us
            t_s = t_us * 1e-6
            net.now_us = t_us
            # Each receiver takes the datagrams due this tick in one pass, in arrival order.
            c0 = clock()
            due = net.due_joined(t_us)
            c1 = clock()
            ns_net += c1 - c0
            for dst, data in due:
                if dst == GCS:
                    g0 = clock()
                    gcs.receive(t_us, data)
                    ns_rx -= g0 - clock()
                else:
                    nodes[dst].radio_in(local(dst, t_us) if clocks else t_us, data)
            c2 = clock()
            ns_fw += c2 - c1
            intr = self.intruders_at(t_s)
            if k % self.sample_div == 0:
                g0 = clock()
                s = gcs.sample(t_s, z, intr)
                ns_gcs -= g0 - clock()
                ts[k_sample], Et[k_sample], Er[k_sample] = t_s, s.E_true, s.E_reported
                robot_xy[k_sample] = z
                intr_xy[k_sample] = intr
                k_sample += 1
                if progress is not None:
                    progress(t_s / self.duration_s)
            if k == n_ticks:
                break
            zm = (z + self.rng_pos.normal(0.0, self.noise_m, z.shape) if self.noise_m > 0 else z).tolist()
            if self.detect_noise_m > 0:  # every robot's detector has its own noise
                det = (intr + self.rng_det.normal(0.0, self.detect_noise_m, (n, *intr.shape))).astype(np.float32)
            else:
                det = (intr.astype(np.float32),) * n  # the sensors' float32, converted once
            if aps_any:
                c0 = clock()
                z = self._step_autopilots(t_us, z, zm, det, local if clocks else None)
                ns_fw += clock() - c0
                net.positions = z
                continue
            c0 = clock()
            u = np.empty((n, 2))
            for i, node in enumerate(nodes):
                x, y = zm[i]
                if not clocks:
                    node.set_position(t_us, x, y)
                    node.set_detections(t_us, det[i])
                    node.tick(t_us)
                else:  # the robot's own clock: 0, 1 or 2 of its ticks fall in this world tick
                    while node.ticks * self.period_us <= local(i, t_us) - self.clock_offset_us[i]:
                        t_loc = self.clock_offset_us[i] + node.ticks * self.period_us
                        node.set_position(t_loc, x, y)
                        node.set_detections(t_loc, det[i])
                        node.tick(t_loc)
                u[i] = node.setpoint
            ns_fw += clock() - c0
            # Vehicle: single integrator (eq. 1) with the vehicle's own speed limit.
            sp = np.hypot(u[:, 0], u[:, 1])
            over = sp > vmax
            if over.any():
                u[over] *= (vmax / sp[over])[:, None]
            z = z + (u + self.disturbance()) * self.dt
            net.positions = z
        wall = time.perf_counter() - wall0
        self.z = z
        gcs.close()
        for node in nodes:
            if isinstance(node, RecordingNode):
                node.close()
        # The ground station's receive timer ran inside the delivery span, the network's
        # transmit timer inside the robots' ticks: each is moved to its own phase.
        ns_tx = net.transmit_ns - tx0
        phases = {"firmware": (ns_fw - ns_rx - ns_tx) * 1e-9, "network": (ns_net + ns_tx) * 1e-9,
                  "groundstation": (ns_gcs + ns_rx) * 1e-9}  # fmt: skip
        phases["world"] = max(0.0, wall - sum(phases.values()))
        return RunResult(
            scenario=self.sc.name, controller=self.controller, seed=self.seed,
            duration_s=n_ticks * self.dt, t_s=ts[:k_sample], E_true=Et[:k_sample], E_reported=Er[:k_sample],
            robot_xy=robot_xy[:k_sample], intruder_xy=intr_xy[:k_sample], wall_s=wall,
            link=gcs.link_summary(), nodes=nodes, signing=gcs.signing_summary(), phases_s=phases,
            flight=gcs.flight_summary(),
        )  # fmt: skip

    def _step_autopilots(self, t_us: int, z: np.ndarray, zm: list, det, local: Callable[[int, int], int] | None
                         ) -> np.ndarray:  # fmt: skip
        """One base tick with simulated autopilots (CONTRACT order): the node hears what its
        autopilot sent since the last tick, ticks, the autopilot hears what the node sent and
        flies. Ideal robots in a mixed swarm move as in :meth:`run` (eq. 1)."""
        nodes, aps, vmax, dt = self.nodes, self.aps, self.vmax, self.dt
        dist = self.disturbance()
        per_robot = dist.ndim == 2
        z = z.copy()
        for i, node in enumerate(nodes):
            ap = aps[i]
            if ap is None:
                x, y = zm[i]
                if local is None:
                    node.set_position(t_us, x, y)
                    node.set_detections(t_us, det[i])
                    node.tick(t_us)
                else:
                    while node.ticks * self.period_us <= local(i, t_us) - self.clock_offset_us[i]:
                        t_loc = self.clock_offset_us[i] + node.ticks * self.period_us
                        node.set_position(t_loc, x, y)
                        node.set_detections(t_loc, det[i])
                        node.tick(t_loc)
                u = node.setpoint.astype(float)
                sp = math.hypot(u[0], u[1])
                if sp > vmax:
                    u *= vmax / sp
                z[i] = z[i] + (u + (dist[i] if per_robot else dist)) * dt
                continue
            vin = self.ap_out[i]
            if local is None:
                if vin:
                    node.vehicle_in(t_us, b"".join(vin))
                    vin.clear()
                node.set_detections(t_us, det[i])
                node.tick(t_us)
            else:
                while node.ticks * self.period_us <= local(i, t_us) - self.clock_offset_us[i]:
                    t_loc = self.clock_offset_us[i] + node.ticks * self.period_us
                    if vin:
                        node.vehicle_in(t_loc, b"".join(vin))
                        vin.clear()
                    node.set_detections(t_loc, det[i])
                    node.tick(t_loc)
            vout = self.veh_out[i]
            if vout:
                ap.receive(t_us, b"".join(vout))
                vout.clear()
            ap.step(t_us, dt, dist[i] if per_robot else dist)
            z[i] = ap.pos
        return z
