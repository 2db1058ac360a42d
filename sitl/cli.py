"""The ``swarmcov`` command line: the composition root of the project.

Bad input (unknown scenario, malformed TOML, out-of-range parameter) prints
one line on stderr, ``swarmcov: error: ...``, and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys

from firmware.params import ParamError

from .world import ScenarioError

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2, like every other bad input
        self.exit(EXIT_USAGE, f"swarmcov: error: {message}\n")


def _finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    return name.strip().upper(), _finite_float(value)


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="built-in name (5r1i, 5r2i, 9r3i, 25r4i) or a TOML file")
    p.add_argument("--controller", help="lloyd (default: the scenario's)")
    p.add_argument("--duration", type=_finite_float, metavar="SECONDS", help="simulated time")
    p.add_argument("--seed", type=int, help="seed of every random stream")
    p.add_argument("--noise", type=_finite_float, metavar="SIGMA", help="own-position noise, m")
    p.add_argument("--detect-noise", type=_finite_float, metavar="SIGMA", help="intruder detection noise, m")
    p.add_argument("--disturbance", type=_finite_float, metavar="D", help="velocity disturbance, m/s")
    p.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="firmware parameter override (repeatable)")  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="swarmcov", description="Coverage-control swarm SITL over MAVLink 2")
    sub = ap.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    run = sub.add_parser("run", help="run one scenario end to end and write logs and figures")
    _add_run_args(run)
    run.add_argument("--out", type=pathlib.Path, default=None, metavar="DIR",
                     help="output directory (default: out/SCENARIO-CONTROLLER)")  # fmt: skip
    run.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    b = sub.add_parser("bench", help="measure control-step cost and SITL real-time factor")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--steps", type=int, default=5000, help="control steps per controller")
    b.add_argument("--duration", type=_finite_float, default=10.0, help="simulated seconds of 9R3I")
    sub.add_parser("scenarios", help="list the built-in scenarios")
    return ap


def _cmd_run(a: argparse.Namespace) -> int:
    from .runner import run_and_write
    from .scenario import load

    sc = load(a.scenario)
    out = a.out or pathlib.Path("out") / f"{sc.name}-{a.controller or sc.controller}"
    summary = run_and_write(sc, out, a, figures=not a.no_figures)
    print(
        f"{summary['scenario']} {summary['controller']}: E0={summary['E0']:.4g} "
        f"E_final={summary['E_final']:.4g} over {summary['duration_s']:g} s "
        f"({summary['realtime_factor']:.1f}x real time) -> {out}"
    )
    return 0


def _cmd_bench(a: argparse.Namespace) -> int:
    from .bench import bench

    res = bench(steps=a.steps, duration_s=a.duration)
    if a.json:
        print(json.dumps(res))
    else:
        for ctl, us in res["control_step_us"].items():
            print(f"control step {ctl:6s} {us:8.2f} us (median of {a.steps})")
        for name, f in res["sitl_realtime_factor"].items():
            print(f"sitl {name:6s} {f:8.1f}x real time")
    return 0


def _cmd_scenarios(a: argparse.Namespace) -> int:
    from .scenario import builtin_names, load

    for name in builtin_names():
        sc = load(name)
        print(f"{name:8s} {len(sc.robots):3d} robots {len(sc.intruders):2d} intruders  {sc.description}")
    return 0


_COMMANDS = {"run": _cmd_run, "bench": _cmd_bench, "scenarios": _cmd_scenarios}


def main(argv: list[str] | None = None) -> int:
    try:
        a = build_parser().parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or a usage error (2, already printed)
        return int(e.code or 0)
    try:
        return _COMMANDS[a.cmd](a)
    except (ScenarioError, ParamError) as e:
        print(f"swarmcov: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("swarmcov: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
