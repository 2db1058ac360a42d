"""The world of a run: a scenario instantiated without its firmware.

:class:`World` resolves a run's options (:class:`RunOptions`) against the scenario and
builds the random streams, the radio network, the ground station, the vehicles' state,
their autopilots and the intruders. Lockstep (:class:`sitl.sim.lockstep.Simulation`) adds N
in-memory firmware nodes; the real-time swarm (:mod:`sitl.sim.realtime`) puts its robots on
sockets.

What a scenario describes (Q, the density, intruder trajectories, ScenarioError) is in
:mod:`sitl.sim.trajectories`. Both ways of running a world return a :class:`RunResult`.
"""

from __future__ import annotations

import math
import pathlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from firmware import init_numba
from firmware.control import MODE_NAMES
from firmware.node import Mission as FirmwareMission
from firmware.params import ParamError, ParamTable
from groundstation.station import SITL_EPOCH_US, GroundStation
from groundstation.station import Mission as GcsMission
from protocol.link import LinkModel
from protocol.signing import AUTOPILOT_LINK_ID, GCS_LINK_ID, SigningConfig, SigningError

from .autopilot import SimAutopilot
from .faults import Fault, FaultPlan
from .network import build_network
from .trajectories import IntruderPaths, ScenarioError

if TYPE_CHECKING:
    from firmware.node import FirmwareNode

    from .scenario import Scenario

__all__ = ["RunOptions", "RunResult", "SampleLog", "World"]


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
    # Faults (sitl/sim/faults.py), over the scenario's [[faults]] (the CLI's --fault).
    faults: list[Fault] = field(default_factory=list)
    # Lockstep: the control-rate work of every robot that can take it (ideal vehicle, no
    # signing, no recording, no fault, one clock) in one compiled call per base tick
    # (firmware.batch.tick_batch; its receive in firmware.rxbatch); False: every robot on its
    # own. Same bytes either way.
    batch: bool = True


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
    faults: list[Fault] = field(default_factory=list)  # the faults applied (sitl/sim/faults.py)
    # Wall seconds spent loading the loop's compiled kernels before it started (lockstep:
    # Simulation.load_kernels; 0.0 when this process had loaded them already). Not in wall_s.
    kernel_load_s: float = 0.0

    @property
    def E0(self) -> float:
        return float(self.E_true[0])

    @property
    def realtime_factor(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else math.inf


class SampleLog:
    """What the ground station's sample ticks record: time, E_true, E_reported, positions."""

    def __init__(self, T: int, n: int, m: int) -> None:
        self.t_s, self.E_true, self.E_reported = np.zeros(T), np.zeros(T), np.zeros(T)
        self.robot_xy = np.zeros((T, n, 2))
        self.intruder_xy = np.zeros((T, m, 2))
        self.k = 0

    def add(self, t_s: float, s, z: np.ndarray, intr: np.ndarray) -> None:
        """One sample ``s`` (a ground-station sample: ``E_true``, ``E_reported``) at ``t_s``."""
        k = self.k
        self.t_s[k], self.E_true[k], self.E_reported[k] = t_s, s.E_true, s.E_reported
        self.robot_xy[k] = z
        self.intruder_xy[k] = intr
        self.k = k + 1

    def series(self) -> dict[str, np.ndarray]:
        """The samples taken, as :class:`RunResult`'s fields."""
        k = self.k
        return {"t_s": self.t_s[:k], "E_true": self.E_true[:k], "E_reported": self.E_reported[:k],
                "robot_xy": self.robot_xy[:k], "intruder_xy": self.intruder_xy[:k]}  # fmt: skip


def _controller_mode(name: str) -> int:
    try:
        return MODE_NAMES.index(name)
    except ValueError:
        raise ScenarioError(f"unknown controller '{name}' (one of: {', '.join(MODE_NAMES)})") from None


class World:
    """A scenario instantiated without its firmware: the run's options resolved, the random
    streams, the radio network, the ground station, vehicles and intruders.

    Lockstep (:class:`Simulation`) adds N in-memory firmware nodes; the real-time swarm
    (:mod:`sitl.sim.realtime`) puts its robots on sockets. ``wall_clock``: the ground station
    signs and verifies on the wall clock (real time), not on the fixed SITL epoch.
    """

    def __init__(self, sc: Scenario, opt: RunOptions | None = None, wall_clock: bool = False) -> None:
        opt = opt or RunOptions()
        init_numba()  # before the ground station and the nodes load their kernels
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
        self._intruder_paths = [tr.position for tr in sc.intruders]
        self._intruders = IntruderPaths(sc.intruders)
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

    def _fault_plan(self, opt: RunOptions) -> FaultPlan | None:
        """The scenario's [[faults]] and the run's, or None (no fault: nothing is checked)."""
        faults = [*self.sc.faults, *opt.faults]
        if not faults:
            return None
        plan = FaultPlan(faults, self.n)
        for f in faults:
            if f.kind == "autopilot" and (f.sysid is None or self.autopilots[f.sysid - 1] == "ideal"):
                raise ScenarioError(f"fault {f.spec()}: robot {f.sysid} has no simulated autopilot ([vehicle] autopilot)")
        return plan

    def signing_for(self, link_id: int) -> SigningConfig | None:
        """The run's signing configuration for the party with ``link_id`` (None unsigned)."""
        sig = self.signing
        if sig is None:
            return None
        sig = sig.for_link(link_id)
        return sig.on_wall_clock() if self.wall_clock else sig

    def intruders_at(self, t_s: float) -> np.ndarray:
        """The intruders' true positions at ``t_s``, (m, 2) float64."""
        return self._intruders.at(t_s)[0]

    def intruder_arrays(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`intruders_at` and the sensors' float32 copy of it, (1, m, 2) (what
        ``np.array(intruder_list(t_s), dtype=np.float32).reshape(1, -1, 2)`` holds), from one
        compiled call (:class:`sitl.sim.trajectories.IntruderPaths`); new arrays."""
        return self._intruders.at(t_s)

    def intruder_detections(self, k0: int, n: int) -> np.ndarray:
        """The sensors' float32 intruders at base ticks k0 .. k0 + n − 1, (n, 1, m, 2): what
        ``np.array([intruder_list(k * period_us * 1e-6) for k in ...], dtype=np.float32)``
        reshaped holds, from one compiled call."""
        return self._intruders.detections(k0, n, self.period_us)

    def intruder_list(self, t_s: float) -> list[float]:
        """:meth:`intruders_at` as one flat list x0, y0, x1, ... (the cheapest to build; an
        array of it in float32 holds what converting the float64 array would)."""
        xy: list[float] = []
        for position in self._intruder_paths:
            xy += position(t_s)
        return xy

    def disturbance(self) -> np.ndarray:
        """Constant wind plus a first-order Gauss-Markov gust (time constant 1 s), m/s."""
        if self.disturbance_mps == 0.0:
            return self.wind
        a = math.exp(-self.dt / 1.0)
        self._dist_state = a * self._dist_state + math.sqrt(1 - a * a) * self.disturbance_mps * (
            self.rng_dist.standard_normal(self._dist_state.shape)
        )
        return self.wind + self._dist_state
