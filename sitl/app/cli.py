"""The ``swarmcov`` command line: the composition root of the project.

Bad input (unknown scenario, malformed TOML, out-of-range parameter) prints
one line on stderr, ``swarmcov: error: ...``, and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

from firmware.params import ParamError

from .link_flags import LINK_FLAGS, add_link_flags
from .viz_cli import add_viz_args
from .viz_cli import finite_float as _finite_float
from .cli_realtime import COMMANDS as _RT_COMMANDS
from .cli_realtime import USAGE_ERRORS as _RT_USAGE_ERRORS
from .cli_realtime import add_parsers as _add_realtime_parsers
from .cli_realtime import signing_key as _signing_key
from .sweep import SweepError
from .viz_cli import VizError
from ..sim.trajectories import ScenarioError

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2, like every other bad input
        self.exit(EXIT_USAGE, f"swarmcov: error: {message}\n")


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    return name.strip().upper(), _finite_float(value)


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return v


def _names(text: str) -> list[str]:
    names = [t.strip() for t in text.split(",")]
    if not names or any(not t for t in names):
        raise argparse.ArgumentTypeError(f"expected a comma-separated list of names, got {text!r}")
    return names


def _add_common_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="built-in name (5r1i, 5r2i, 9r3i, 25r4i) or a TOML file")
    p.add_argument("--duration", type=_finite_float, metavar="SECONDS", help="simulated time")
    p.add_argument("--noise", type=_finite_float, metavar="SIGMA", help="own-position noise, m")
    p.add_argument("--detect-noise", type=_finite_float, metavar="SIGMA", help="intruder detection noise, m")
    p.add_argument("--disturbance", type=_finite_float, metavar="D", help="velocity disturbance, m/s")
    p.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="firmware parameter override (repeatable)")  # fmt: skip


def _fault(text: str):
    from ..sim.faults import parse_spec

    try:
        return parse_spec(text)
    except ScenarioError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--fault: ")) from None


def _fault_set(text: str):
    """A sweep's --fault value: one run's faults, ';' between them, or none."""
    return [] if text.strip() == "none" else [_fault(s) for s in text.split(";")]


def _add_run_args(p: argparse.ArgumentParser) -> None:
    _add_common_args(p)
    p.add_argument("--fault", type=_fault, action="append", default=[], metavar="SPEC",
                   help="inject a fault (repeatable): death:SYSID@T, join:SYSID@T, gps|radio|detect|"
                        "autopilot:SYSID@T+D, gcs@T+D (docs/survival.md)")  # fmt: skip
    p.add_argument("--controller", help="lloyd, scat or rafc (default: the scenario's)")
    p.add_argument("--seed", type=int, help="seed of every random stream")
    add_link_flags(p)
    add_viz_args(p)


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="swarmcov", description="Coverage-control swarm SITL over MAVLink 2")
    sub = ap.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    run = sub.add_parser("run", help="run one scenario end to end and write logs and figures")
    _add_run_args(run)
    run.add_argument("--out", type=pathlib.Path, default=None, metavar="DIR",
                     help="output directory (default: out/SCENARIO-CONTROLLER)")  # fmt: skip
    run.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    run.add_argument("--tlog-zero-time", action="store_true",
                     help="telemetry.tlog timestamps from 0 (default: Unix-epoch µs, as MAVProxy writes them)")  # fmt: skip
    run.add_argument("--signing-key", type=_signing_key, metavar="HEX|PASSPHRASE",
                     help="MAVLink 2 signing on every link: 64 hex digits, or a passphrase (SHA-256)")  # fmt: skip
    sw = sub.add_parser("sweep", help="run a grid of controllers x link settings x seeds into sweep.csv")
    _add_common_args(sw)
    sw.add_argument("--controller", type=_names, metavar="NAME,...",
                    help="controllers to compare, e.g. lloyd,scat,rafc (default: the scenario's)")  # fmt: skip
    sw.add_argument("--seeds", type=_positive_int, default=1, metavar="N", help="seeds per grid point")
    sw.add_argument("--seed", type=int, metavar="FIRST", help="first seed (default: the scenario's)")
    sw.add_argument("--workers", type=_positive_int, metavar="N",
                    help="local worker processes (default: the number of CPUs)")  # fmt: skip
    sw.add_argument("--dask", metavar="ADDRESS", help="send the runs to a Dask scheduler (tcp://host:8786)")
    sw.add_argument("--out", type=pathlib.Path, required=True, metavar="DIR",
                    help="sweep.csv, sweep.json and figures/ (re-run the same command to resume)")  # fmt: skip
    sw.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    add_link_flags(sw, many=True)
    sw.add_argument("--fault", type=_fault_set, action="append", default=[], metavar="SPEC[;SPEC...]|none",
                    help="a value of the fault axis (repeatable): one run's faults, or none")  # fmt: skip
    b = sub.add_parser("bench", help="measure control-step cost, SITL real-time factor and sweep throughput")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--steps", type=int, default=5000, help="control steps per controller")
    b.add_argument("--duration", type=_finite_float, default=10.0,
                   help="simulated seconds of 9R3I (25R4I half of it, 100R2I a fifth, 250R4I a tenth)")  # fmt: skip
    b.add_argument("--figure", type=pathlib.Path, metavar="PNG", help="also draw the scaling figure to PNG")
    b.add_argument("--markdown-from", type=pathlib.Path, metavar="JSON",
                   help="measure nothing: print the scaling and control-step tables of a saved --json result")  # fmt: skip
    b.add_argument("--into", type=pathlib.Path, metavar="MD",
                   help="with --markdown-from: rewrite each table MD holds between its markers")  # fmt: skip
    sub.add_parser("scenarios", help="list the built-in scenarios")
    dl = sub.add_parser("dialect", help="install the swarmcov MAVLink dialect into pymavlink (MAVProxy, mavlogdump)")
    dl.add_argument("action", choices=("install", "uninstall", "path"),
                    help="install: XML and modules into pymavlink's dialects; path: where they go")  # fmt: skip
    dl.add_argument("--pymavlink", type=pathlib.Path, metavar="DIR",
                    help="the pymavlink package directory (default: this Python's)")  # fmt: skip
    fz = sub.add_parser("fuzz", help="valid, mutated and random MAVLink at every input; invariants checked")
    fz.add_argument("--frames", type=_positive_int, default=100_000, metavar="N", help="frames per target")
    fz.add_argument("--seed", type=int, default=1, metavar="S")
    fz.add_argument("--target", type=_names, metavar="NAME,...",
                    help="radio, radio-signed, vehicle, vehicle-signed, gcs, params (default: all)")  # fmt: skip
    fz.add_argument("--json", action="store_true", help="one JSON object per target")
    pp = sub.add_parser("paper", help="rerun the paper's scenarios and write its figures and paper.md")
    pp.add_argument("--out", type=pathlib.Path, default=pathlib.Path("out/paper"), metavar="DIR")
    pp.add_argument("--duration", type=_finite_float, default=10.0, help="simulated seconds per run")
    run.add_argument("--record", type=pathlib.Path, metavar="DIR",
                     help="record every robot's inputs and outputs to DIR/robot-N.swcrec (swarmcov replay)")  # fmt: skip
    _add_realtime_parsers(sub, _add_run_args, _finite_float, _param)
    return ap


def _cmd_run(a: argparse.Namespace) -> int:
    from .runner import run_and_write
    from ..sim.scenario import load

    sc = load(a.scenario)
    out = a.out or pathlib.Path("out") / f"{sc.name}-{a.controller or sc.controller}"
    summary = run_and_write(sc, out, a, figures=not a.no_figures)
    print(
        f"{summary['scenario']} {summary['controller']}: E0={summary['E0']:.4g} "
        f"E_final={summary['E_final']:.4g} over {summary['duration_s']:g} s "
        f"({summary['realtime_factor']:.1f}x real time, after {summary['kernel_load_s']:.2f} s loading kernels"
        f") -> {out}"
    )
    return 0


def _cmd_sweep(a: argparse.Namespace) -> int:
    from .sweep import build_spec, run_sweep

    axes = {lf.column: getattr(a, lf.flag) for lf in LINK_FLAGS if getattr(a, lf.flag) is not None}
    if a.fault:  # each --fault is one value of the fault axis
        axes["fault"] = [";".join(f.spec() for f in fs) if fs else "none" for fs in a.fault]
    fixed = {"ge": list(a.ge)} if a.ge is not None else {}
    spec = build_spec(a.scenario, a.controller, axes, a.seeds, a.seed, a.duration, fixed,
                      a.noise, a.detect_noise, a.disturbance, dict(a.param))  # fmt: skip
    try:
        res = run_sweep(spec, a.out, workers=a.workers, dask_address=a.dask, progress=not a.quiet,
                        figures=not a.no_figures)  # fmt: skip
    except KeyboardInterrupt:
        print(f"swarmcov: interrupted; finished rows are in {a.out / 'sweep.csv'}, "
              "run the same command again to resume", file=sys.stderr)  # fmt: skip
        return 130
    rate = f", {res.runs_per_min:.1f} runs/min" if res.ran else ""
    print(f"{spec.scenario_name}: {len(res.rows)} runs in {a.out / 'sweep.csv'} "
          f"({res.ran} run now, {res.skipped} already there{rate})")  # fmt: skip
    return 0


def _cmd_fuzz(a: argparse.Namespace) -> int:
    from .fuzz import TARGETS, format_report, run_fuzz

    targets = tuple(a.target or TARGETS)
    bad = [t for t in targets if t not in TARGETS]
    if bad:
        raise ScenarioError(f"--target: unknown target '{bad[0]}' (one of: {', '.join(TARGETS)})")

    def show(r) -> None:
        print(json.dumps(r.as_dict()) if a.json else format_report(r), flush=True)

    reports = run_fuzz(a.frames, a.seed, targets, progress=show)
    failed = sum(r.exceptions + r.violations for r in reports)
    if not a.json:
        total = sum(r.frames for r in reports)
        print(f"fuzz: {total} frames over {len(reports)} targets, seed {a.seed}: "
              f"{sum(r.exceptions for r in reports)} exceptions, {sum(r.violations for r in reports)} violations")
    return 1 if failed else 0


def _cmd_bench(a: argparse.Namespace) -> int:
    from .bench import bench

    if a.markdown_from is not None:
        from .bench import markdown_tables, rewrite_page

        try:
            res = json.loads(a.markdown_from.read_text(encoding="utf-8"))
            tables = markdown_tables(res)
        except (OSError, ValueError, KeyError, TypeError, IndexError) as e:
            raise ScenarioError(f"{a.markdown_from}: not a swarmcov bench --json result ({e})") from None
        if a.into is None:
            print("\n\n".join(t for _, _, t in tables))
            return 0
        try:
            a.into.write_text(rewrite_page(a.into.read_text(encoding="utf-8"), res), encoding="utf-8")
        except (OSError, ValueError) as e:
            raise ScenarioError(f"{a.into}: {e}") from None
        return 0
    if a.into is not None:
        raise ScenarioError("--into needs --markdown-from")
    if not a.duration > 0:
        raise ScenarioError(f"--duration must be positive, got {a.duration:g}")
    res = bench(steps=a.steps, duration_s=a.duration)
    if a.figure is not None:
        from .bench import scaling_figure

        scaling_figure(res["scaling"], a.figure)
    if a.json:
        print(json.dumps(res))
    else:
        for ctl, us in res["control_step_us"].items():
            ns = res["compiled_step_ns"][ctl]
            print(f"control step {ctl:6s} {us:8.2f} us (median of {a.steps}; compiled step alone {ns:.0f} ns)")
        for name, q in res["ratios"].items():
            print(f"ratio {name:18s} {q:8.3f}")
        for msg, w in res["telemetry_task_us"].items():
            print(f"send {msg:19s} {w['python']:6.2f} us pymavlink, {w['compiled']:6.2f} us compiled "
                  f"(encoder alone {res['encoder_ns'][msg]:.0f} ns)")  # fmt: skip
        print(f"{'robots':>6s} {'scenario':8s} {'sim s':>6s} {'x real time':>11s} {'us/robot-tick':>13s}"
              "  firmware network  gcs  world")  # fmt: skip
        for r in res["scaling"]:
            sh = r["share"]
            print(f"{r['robots']:6d} {r['scenario']:8s} {r['sim_s']:6g} {r['realtime_factor']:11.1f} "
                  f"{r['robot_tick_us']:13.2f}  {sh['firmware']:8.0%} {sh['network']:7.0%} "
                  f"{sh['groundstation']:4.0%} {sh['world']:6.0%}")  # fmt: skip
        print(f"sweep 9r3i {res['sweep_runs_per_min']:8.1f} runs/min "
              f"({res['sweep_runs']} runs of {res['sweep_run_s']:g} s, {res['sweep_workers']} workers)")
    return 0


def _cmd_paper(a: argparse.Namespace) -> int:
    from .paper import run_paper

    if not a.duration > 0:
        raise ScenarioError(f"--duration must be positive, got {a.duration:g}")
    run_paper(a.out, a.duration, progress=lambda msg: print(f"swarmcov paper: {msg}", file=sys.stderr))
    print(f"wrote {a.out / 'paper.md'} and figures")
    return 0


def _cmd_scenarios(a: argparse.Namespace) -> int:
    from ..sim.scenario import builtin_names, load

    for name in builtin_names():
        sc = load(name)
        print(f"{name:8s} {len(sc.robots):3d} robots {len(sc.intruders):2d} intruders  {sc.description}")
    return 0


def _cmd_dialect(a: argparse.Namespace) -> int:
    from protocol import dialect_install as d

    if a.action == "path":
        files = d.installed_files(a.pymavlink)
    else:
        try:
            files = (d.install if a.action == "install" else d.uninstall)(a.pymavlink)
        except d.DialectError as e:
            raise ScenarioError(str(e)) from None
    for f in files:
        print(f)
    if a.action == "install":
        print("load it with --dialect swarmcov (MAVProxy, mavlogdump.py, mavloss.py) or MAVLINK_DIALECT=swarmcov",
              file=sys.stderr)  # fmt: skip
    return 0


_COMMANDS = {"run": _cmd_run, "sweep": _cmd_sweep, "bench": _cmd_bench, "scenarios": _cmd_scenarios,
             "fuzz": _cmd_fuzz, "paper": _cmd_paper, "dialect": _cmd_dialect, **_RT_COMMANDS}


def main(argv: list[str] | None = None) -> int:
    try:
        a = build_parser().parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or a usage error (2, already printed)
        return int(e.code or 0)
    try:
        return _COMMANDS[a.cmd](a)
    except (ScenarioError, ParamError, SweepError, VizError, *_RT_USAGE_ERRORS) as e:
        print(f"swarmcov: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("swarmcov: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
