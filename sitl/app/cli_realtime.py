"""The real-time subcommands of ``swarmcov``: firmware, sitl, gcs, replay.

``swarmcov firmware`` is one robot as it runs on a companion computer;
``swarmcov sitl SCENARIO --realtime`` the world on the wall clock (robots in this
process or, with ``--processes``, as ``swarmcov firmware`` processes);
``swarmcov gcs`` the ground station listening to a live swarm; ``swarmcov replay``
re-runs a firmware on its recording and checks every byte it sends.

``--signing-key`` (64 hex digits or a passphrase) or ``--signing-key-file`` (the key
on the file's first line, or a ``[signing]`` table in a ``.toml`` file, as in a
scenario) turn on MAVLink 2 signing; a replay of a signed recording needs the key
again, and a key whose fingerprint is not the recording's is refused.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import signal
import sys
import time
import tomllib
from collections.abc import Callable

from firmware.params import ParamError

from ..sim.trajectories import ScenarioError
from .viz_cli import add_viz_args, open_viz


class UsageError(ValueError):
    """Bad input to a real-time command (an unusable recording or connection string)."""


#: Errors of these commands that are bad input: one line, exit status 2.
USAGE_ERRORS: tuple[type[Exception], ...] = (UsageError,)


def _usage_errors(cmd: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Turn the lazily imported modules' input errors into :class:`UsageError`."""

    def run(a: argparse.Namespace) -> int:
        from firmware.record import RecordingError
        from protocol.transport import TransportError

        try:
            return cmd(a)
        except (RecordingError, TransportError) as e:
            raise UsageError(str(e)) from None

    return run


def _sysid(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 1 <= v <= 250:
        raise argparse.ArgumentTypeError(f"sysid must be in 1..250, got {v}")
    return v


def _port_offset(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= v <= 50000:
        raise argparse.ArgumentTypeError(f"port offset must be in 0..50000, got {v}")
    return v


def signing_key(text: str) -> str:
    """argparse type of --signing-key: 64 hex digits or a passphrase, checked now."""
    from protocol.signing import SigningError, key_from_text

    try:
        key_from_text(text)
    except SigningError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def _add_signing_args(p: argparse.ArgumentParser, what: str, key_file: bool = True) -> None:
    g = p.add_mutually_exclusive_group() if key_file else p
    g.add_argument("--signing-key", type=signing_key, metavar="HEX|PASSPHRASE",
                   help=f"MAVLink 2 signing key {what}: 64 hex digits, or a passphrase (SHA-256)")  # fmt: skip
    if key_file:
        g.add_argument("--signing-key-file", type=pathlib.Path, metavar="FILE",
                       help="the signing key from a file: its first line, or a [signing] table (FILE.toml)")  # fmt: skip


def signing_from_args(a: argparse.Namespace):
    """The SigningConfig of ``--signing-key`` / ``--signing-key-file``, or None."""
    from protocol.signing import SigningConfig, SigningError

    from ..sim.scenario import parse_signing

    text, path = getattr(a, "signing_key", None), getattr(a, "signing_key_file", None)
    if text is None and path is None:
        return None
    try:
        if path is None:
            return SigningConfig.from_text(text)
        try:
            raw = path.read_text()
        except OSError as e:
            raise UsageError(f"{path}: {e.strerror or e}") from None
        if path.suffix != ".toml":
            return SigningConfig.from_text(raw.split("\n", 1)[0].rstrip("\r"))
        try:
            table = tomllib.loads(raw).get("signing")
        except tomllib.TOMLDecodeError as e:
            raise UsageError(f"{path}: {e}") from None
        if not isinstance(table, dict):
            raise UsageError(f"{path}: expected a [signing] table")
        return parse_signing(table, f"{path} [signing]")
    except SigningError as e:
        raise UsageError(str(e)) from None


def add_parsers(sub, add_run_args: Callable, finite_float: Callable, param_arg: Callable) -> None:
    """Add the real-time subcommands to the ``swarmcov`` subparsers."""
    fw = sub.add_parser("firmware", help="run one robot in real time on a vehicle link and a radio link")
    fw.add_argument("--sysid", type=_sysid, required=True, help="MAVLink system id of this robot (1..250)")
    fw.add_argument("--vehicle", required=True, metavar="URL",
                    help="link to the autopilot or simulator (udpin:, udpout:, tcp:, tcpin:, serial device)")  # fmt: skip
    fw.add_argument("--radio", required=True, metavar="URL", help="link to the swarm radio and ground station")
    fw.add_argument("--mission", required=True, metavar="SCENARIO|FILE",
                    help="domain Q, density and origin: a scenario name or TOML file, or a mission JSON file")  # fmt: skip
    fw.add_argument("--params", type=pathlib.Path, metavar="FILE",
                    help="parameter overrides, NAME = value (TOML) or {\"NAME\": value} (JSON)")  # fmt: skip
    fw.add_argument("--param", type=param_arg, action="append", default=[], metavar="NAME=VALUE",
                    help="parameter override (repeatable; over --params), e.g. COV_AUTO_START=1")  # fmt: skip
    fw.add_argument("--prepare", action="store_true",
                    help="compile the kernels into the cache, print the start-up time and exit (for an image build)")  # fmt: skip
    fw.add_argument("--duration", type=finite_float, metavar="SECONDS", help="stop after this long")
    fw.add_argument("--record", type=pathlib.Path, metavar="FILE", help="record inputs and outputs for replay")
    fw.add_argument("--stats", action="store_true", help="print the loop statistics as JSON at exit")
    fw.add_argument("--fault", action="append", default=[], metavar="SPEC",
                    help="this robot's own life (repeatable): join:SYSID@T boots it at T s, death:SYSID@T "
                         "stops it for good at T s (the simulator applies the other kinds on its links)")  # fmt: skip
    fw.add_argument("--fault-clock", choices=("start", "signal"), default="start",
                    help="what --fault times count from: this process's start, or the first SIGUSR1 "
                         "(the simulator's time zero)")  # fmt: skip
    _add_signing_args(fw, "on both links (radio link id = sysid)")

    st = sub.add_parser("sitl", help="run a scenario on the wall clock over real UDP sockets")
    add_run_args(st)
    st.add_argument("--realtime", action="store_true", help="wall-clock world, robots on real sockets")
    st.add_argument("--processes", action="store_true", help="every robot a `swarmcov firmware` process")
    st.add_argument("--port-offset", type=_port_offset, default=0, metavar="K",
                    help="add K to every public port (ground station 14550, API 14540+i)")  # fmt: skip
    st.add_argument("--out", type=pathlib.Path, default=None, metavar="DIR",
                    help="output directory (default: out/SCENARIO-CONTROLLER-realtime)")  # fmt: skip
    st.add_argument("--record", type=pathlib.Path, metavar="DIR", help="record every robot to DIR/robot-N.swcrec")
    st.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    st.add_argument("--tlog-zero-time", action="store_true",
                    help="telemetry.tlog timestamps from 0 (default: Unix-epoch µs, as MAVProxy writes them)")  # fmt: skip
    _add_signing_args(st, "on every link, over the scenario's [signing]", key_file=False)

    g = sub.add_parser("gcs", help="ground station: listen to a live swarm, write tlog, coverage.csv, figures")
    g.add_argument("--listen", default="udpin:0.0.0.0:14550", metavar="URL",
                   help="where to listen (default udpin:0.0.0.0:14550)")  # fmt: skip
    g.add_argument("--out", type=pathlib.Path, required=True, metavar="DIR")
    g.add_argument("--scenario", required=True, metavar="NAME|FILE", help="the swarm's scenario: Q and density")
    g.add_argument("--duration", type=finite_float, metavar="SECONDS", help="stop after this long (default: Ctrl-C)")
    g.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    g.add_argument("--tlog-zero-time", action="store_true",
                   help="telemetry.tlog timestamps from 0 (default: Unix-epoch µs, as MAVProxy writes them)")  # fmt: skip
    g.add_argument("--resume", action="store_true",
                   help="restart after a crash: cut the tlog back to its last whole record and write on")  # fmt: skip
    add_viz_args(g, lockstep=False)
    _add_signing_args(g, "the swarm signs with: unsigned, badly signed and replayed frames are dropped")

    rp = sub.add_parser("replay", help="re-run a recorded firmware and check every byte it sends")
    rp.add_argument("file", type=pathlib.Path, metavar="FILE")
    _add_signing_args(rp, "of a signed recording (checked against the recorded key fingerprint)")


def _load_mission(text: str):
    from firmware.node import Mission

    from ..sim.scenario import load

    p = pathlib.Path(text)
    if p.suffix == ".json":
        try:
            d = json.loads(p.read_text())
            import numpy as np

            return Mission(np.array(d["domain"], dtype=float), float(d.get("amp", 0.64)),
                           float(d.get("sigma", 0.5)), float(d.get("base", 1.0)),
                           tuple(d.get("origin", Mission.origin)))  # fmt: skip
        except OSError as e:
            raise ScenarioError(f"{p}: {e.strerror or e}") from None
        except (ValueError, KeyError, TypeError) as e:
            raise ScenarioError(f"{p}: bad mission file ({e})") from None
    sc = load(text)
    return Mission(sc.domain, sc.density.amp, sc.density.sigma, sc.density.base, sc.origin)


def _load_params(path: pathlib.Path | None) -> dict[str, float]:
    if path is None:
        return {}
    try:
        text = path.read_text()
    except OSError as e:
        raise ParamError(f"{path}: {e.strerror or e}") from None
    try:
        d = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as e:
        raise ParamError(f"{path}: {e}") from None
    if not isinstance(d, dict) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                          for v in d.values()):  # fmt: skip
        raise ParamError(f"{path}: expected NAME = number entries")
    return {str(k).upper(): float(v) for k, v in d.items()}


def _own_faults(a: argparse.Namespace) -> tuple[int | None, int | None]:
    """``swarmcov firmware --fault``: (boot, death) in µs after the fault clock's zero."""
    from ..sim.faults import parse_spec

    boot = death = None
    for text in a.fault:
        f = parse_spec(text)
        if f.kind not in ("death", "join"):
            raise ScenarioError(f"--fault {text}: a firmware takes death and join only "
                                f"(the simulator applies {f.kind} faults on its links)")  # fmt: skip
        if f.sysid != a.sysid:
            raise ScenarioError(f"--fault {text}: robot {f.sysid} is not this one (--sysid {a.sysid})")
        us = round(f.t_s * 1e6)
        if f.kind == "join":
            boot = us if boot is None else max(boot, us)
        else:
            death = us if death is None else min(death, us)
    return boot, death


class _Life:
    """A firmware process's own faults on its fault clock: it boots at its join time (silent
    before), stops ticking and sending at its death and idles until stopped. The clock starts
    at this process's start, or (``signal``) at the first SIGUSR1: a simulator sends it at its
    time 0 and starts the process with SIGUSR1 blocked, so an early one waits for the handler."""

    def __init__(self, a: argparse.Namespace) -> None:
        from firmware.runtime import monotonic_us

        self.now = monotonic_us
        self.boot_us, self.death_us = _own_faults(a)
        self.zero = monotonic_us() if a.fault_clock == "start" else None
        self.record: dict[str, float] = {}  # booted_s, died_s on the fault clock
        if a.fault_clock == "signal":
            signal.signal(signal.SIGUSR1, self._zero)
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGUSR1})

    def _zero(self, signum, frame) -> None:
        if self.zero is None:
            self.zero = self.now()

    def at(self, us: int | None) -> bool:
        """The fault clock has reached ``us``."""
        return us is not None and self.zero is not None and self.now() >= self.zero + us

    def _mark(self, key: str) -> None:
        if self.zero is not None:
            self.record[key] = round((self.now() - self.zero) * 1e-6, 3)

    def run(self, rt, duration_s: float | None, stopping: list[bool], faults: bool):
        """``rt.run`` within its life; ``duration_s`` counts from now, a join's wait included."""
        end = None if duration_s is None else self.now() + round(duration_s * 1e6)

        def over() -> bool:
            return stopping[0] or (end is not None and self.now() >= end)

        stats = rt.stats
        while self.boot_us is not None and not over() and not self.at(self.boot_us):  # not booted yet
            time.sleep(0.002)
        if not over():
            if faults:
                self._mark("booted_s")
            left = None if end is None else (end - self.now()) * 1e-6
            stats = rt.run(left, stop=lambda: stopping[0] or self.at(self.death_us))
        if self.at(self.death_us) and not stopping[0]:  # dead: no ticks, nothing sent, until stopped
            self._mark("died_s")
            while not over():
                time.sleep(0.02)
        return stats


def cmd_firmware(a: argparse.Namespace) -> int:
    from firmware.runtime import FirmwareRuntime
    from protocol.transport import open_link

    t0 = time.monotonic()
    life = _Life(a)
    mission = _load_mission(a.mission)
    params = _load_params(a.params)
    params.update(dict(a.param))
    if a.prepare:  # build one node: every kernel compiled (or loaded) from the cache
        from firmware.node import FirmwareNode

        FirmwareNode(a.sysid, mission, lambda b: None, params, vehicle_out=lambda b: None)
        print(f"swarmcov firmware: kernels ready in {time.monotonic() - t0:.2f} s", file=sys.stderr, flush=True)
        return 0
    signing = signing_from_args(a)
    if signing is not None:
        signing = signing.for_link(a.sysid)
    stopping = [False]

    def _stop(signum, frame) -> None:  # SIGTERM from a simulator or a service manager: finish the tick
        stopping[0] = True

    signal.signal(signal.SIGTERM, _stop)
    vehicle = open_link(a.vehicle)
    try:
        radio = open_link(a.radio)
    except Exception:
        vehicle.close()
        raise
    try:
        rt = FirmwareRuntime(a.sysid, mission, vehicle, radio, params, record=a.record, signing=signing)
    except Exception:
        vehicle.close()
        radio.close()
        raise
    startup_s = time.monotonic() - t0  # the kernel cache makes this short after the first start
    print(f"swarmcov firmware: sysid {a.sysid} ready in {startup_s:.2f} s", file=sys.stderr, flush=True)
    try:
        stats = life.run(rt, a.duration, stopping, bool(a.fault))
    except KeyboardInterrupt:
        stats = rt.stats
    finally:
        rt.close()
    if a.stats:
        counters = rt.signing_counters()
        extra = {} if counters is None else {"signing": counters}
        if a.fault:
            extra["life"] = life.record
        print(json.dumps({"sysid": a.sysid, "startup_s": round(startup_s, 3), **stats.as_dict(), **extra}),
              flush=True)  # fmt: skip
    return 0


def cmd_sitl(a: argparse.Namespace) -> int:
    from .runner import options_from_args
    from ..sim.scenario import load

    sc = load(a.scenario)
    if not a.realtime:
        if a.processes:
            raise ScenarioError("--processes needs --realtime")
        from .runner import run_and_write

        out = a.out or pathlib.Path("out") / f"{sc.name}-{a.controller or sc.controller}"
        s = run_and_write(sc, out, a, figures=not a.no_figures)
        print(f"{s['scenario']} {s['controller']}: E0={s['E0']:.4g} E_final={s['E_final']:.4g} -> {out}")
        return 0
    from ..sim.realtime import RealtimeError, RealtimeOptions
    from .runner import run_realtime

    if a.animate:
        raise ScenarioError("--animate is for lockstep runs (swarmcov run, or sitl without --realtime)")

    out = a.out or pathlib.Path("out") / f"{sc.name}-{a.controller or sc.controller}-realtime"
    opt = options_from_args(a, out)
    opt.record_dir = None  # the real-time robots record themselves
    rt = RealtimeOptions(processes=a.processes, port_offset=a.port_offset, record_dir=a.record)
    out.mkdir(parents=True, exist_ok=True)
    viz = open_viz(sc.domain, out, a)  # run.mcap and --live: the world's ground station feeds them
    try:
        s = run_realtime(sc, out, opt, rt, figures=not a.no_figures, sink=viz)
    except RealtimeError as e:  # a firmware failed or never started: the swarm was stopped
        print(f"swarmcov: error: {e}", file=sys.stderr)
        return 1
    finally:
        if viz is not None:
            viz.close()
    r = s["realtime"]
    loops = r["firmware_loops"].values()
    slips = sum(v.get("slips", 0) for v in loops)
    overruns = sum(v.get("overruns", 0) for v in loops)
    print(f"{s['scenario']} {s['controller']} real time ({r['mode']}): E0={s['E0']:.4g} "
          f"E_final={s['E_final']:.4g} over {s['duration_s']:g} s; firmware slips {slips}, overruns {overruns}, "
          f"world slips {r['world_loop']['slips']}; ground station port {r['ports']['gcs']} -> {out}")  # fmt: skip
    return 0


def cmd_gcs(a: argparse.Namespace) -> int:
    from groundstation.live import run_gcs
    from groundstation.station import Mission

    from ..sim.scenario import load

    sc = load(a.scenario)
    mission = Mission(sc.domain, sc.density.amp, sc.density.sigma, sc.density.base)
    signing = signing_from_args(a)
    a.out.mkdir(parents=True, exist_ok=True)
    viz = open_viz(sc.domain, a.out, a)  # run.mcap and --live, fed by the ground station
    stopping = [False]

    def _stop(signum, frame) -> None:  # SIGTERM or Ctrl-C: stop listening, write the outputs
        stopping[0] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        s = run_gcs(a.listen, a.out, mission, a.duration, sc.sample_hz, figures=not a.no_figures,
                    title=f"{sc.name.upper()} live", stop=lambda: stopping[0], signing=signing,
                    sink=viz, tlog_zero_time=a.tlog_zero_time, resume=a.resume)  # fmt: skip
    finally:
        if viz is not None:
            viz.close()
    sig = s.get("signing")
    signed = "" if sig is None else (f"; signed: {sig['accepted']} accepted, "
                                     f"{sig['unsigned'] + sig['bad_signature'] + sig['replayed']} rejected")  # fmt: skip
    print(f"gcs: {len(s['robots'])} robots heard over {s['duration_s']:g} s{signed} -> {a.out}")
    return 0


def cmd_replay(a: argparse.Namespace) -> int:
    from firmware.record import load, replay

    sig = signing_from_args(a)
    res = replay(load(a.file), None if sig is None else sig.key)
    print(res.message, file=sys.stdout if res.match else sys.stderr)
    return 0 if res.match else 1


COMMANDS = {name: _usage_errors(cmd) for name, cmd in
            (("firmware", cmd_firmware), ("sitl", cmd_sitl), ("gcs", cmd_gcs), ("replay", cmd_replay))}
