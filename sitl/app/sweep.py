"""``swarmcov sweep``: coverage against link quality, over a grid of runs.

The grid is controllers x every combination of the swept link values x seeds.
Each run is one lockstep simulation of the scenario (no tlog, no CSVs: only the
numbers of :func:`sitl.app.metrics.metrics_of`). Runs go to local worker processes
(:class:`concurrent.futures.ProcessPoolExecutor`) or, with ``--dask ADDRESS``,
to a Dask distributed scheduler.

``DIR/sweep.json`` holds the sweep's parameters; ``DIR/sweep.csv`` gets one row
per finished run, appended and flushed as it completes, so an interrupted sweep
keeps what it finished. Running the same command again resumes: rows already in
the file (same key columns) are skipped. A directory holding a sweep with other
parameters (grid, duration, scenario, options) is refused, never mixed. Once
every row is in, the file is rewritten in grid order and the figures are drawn:
``DIR/figures/E_vs_<axis>.png``, E_true (mean of its last half) against each swept
axis, one line per controller, mean ± standard deviation over seeds.
"""

from __future__ import annotations

import csv
import gc
import hashlib
import io
import itertools
import json
import math
import multiprocessing
import os
import pathlib
import signal
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from typing import Any

from .link_flags import LINK_FLAGS
from ..sim.trajectories import ScenarioError

SWEEP_VERSION = 1
#: Metric columns, after the key columns (controller, axes, seed).
METRICS = ("E0", "E_final", "E_mean_last_half", "E_gap_mean_last_half", "t_5pct_s", "loss_measured",
           "frames_received", "crc_bad", "wall_s")  # fmt: skip
#: With a fault axis, also: each fault's recover_s (docs/survival.md), ';' between the faults
#: of one run in the order of its ``fault`` column, empty where it never settles (or no fault).
FAULT_METRICS = ("recover_s",)
_FIELD_OF = {lf.column: lf.field for lf in LINK_FLAGS}
_ALWAYS = ("loss", "latency_ms")  # columns present even when not swept (empty: the scenario's)


class SweepError(ValueError):
    """A sweep cannot start or resume; the message is one line for the user."""


FAULT_AXIS = "fault"  # sweep.csv column of the --fault axis: one run's fault specs
NO_FAULT = "none"


def fmt_value(v: Any) -> str:
    """Canonical text of a grid value (the resume key compares these strings)."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):  # the fault axis
        return v
    f = float(v)
    return str(int(f)) if f.is_integer() and abs(f) < 1e15 else repr(f)


def _fmt_metric(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, int):
        return str(v)
    return f"{float(v):.9g}"


@dataclass
class SweepSpec:
    """What a sweep runs. ``axes`` maps a sweep.csv column (``loss``, ``latency_ms`` ...) to its values."""

    scenario_text: str
    scenario_source: str
    scenario_name: str
    controllers: list[str]
    axes: dict[str, list[float]]
    seeds: list[int]
    duration_s: float
    fixed_links: dict[str, Any] = field(default_factory=dict)  # e.g. ge: set for every run
    noise_m: float | None = None
    detect_noise_m: float | None = None
    disturbance_mps: float | None = None
    params: dict[str, float] = field(default_factory=dict)

    # ------------------------------------------------------------------ layout
    @property
    def axis_columns(self) -> list[str]:
        cols = list(_ALWAYS)
        cols += [lf.column for lf in LINK_FLAGS if lf.column in self.axes and lf.column not in _ALWAYS]
        if FAULT_AXIS in self.axes:
            cols.append(FAULT_AXIS)
        return cols

    @property
    def key_columns(self) -> list[str]:
        return ["controller", *self.axis_columns, "seed"]

    @property
    def columns(self) -> list[str]:
        extra = FAULT_METRICS if FAULT_AXIS in self.axes else ()
        return [*self.key_columns, *METRICS, *extra]

    def parameters(self) -> dict[str, Any]:
        """Everything that decides a row's numbers (stored in sweep.json, compared on resume)."""
        p = {
            "version": SWEEP_VERSION,
            "scenario": self.scenario_name,
            "scenario_source": self.scenario_source,
            "scenario_sha256": hashlib.sha256(self.scenario_text.encode()).hexdigest(),
            "controllers": self.controllers,
            "axes": {c: self.axes[c] for c in self.axis_columns if c in self.axes},
            "seeds": self.seeds,
            "duration_s": self.duration_s,
            "fixed_links": self.fixed_links,
            "noise_m": self.noise_m,
            "detect_noise_m": self.detect_noise_m,
            "disturbance_mps": self.disturbance_mps,
            "params": self.params,
            "columns": self.columns,
        }
        return json.loads(json.dumps(p))

    # ------------------------------------------------------------------ grid
    def link_settings(self, point: dict[str, Any]) -> dict[str, Any]:
        out = dict(self.fixed_links)
        for col in self.axes:
            if col != FAULT_AXIS:
                out[_FIELD_OF[col]] = point[col]
        return out

    def grid(self) -> list[dict[str, Any]]:
        """Every run, in grid order: controller, then axes (first varies slowest), then seed."""
        cols = [c for c in self.axis_columns if c in self.axes]
        runs = []
        for ctl in self.controllers:
            for values in itertools.product(*(self.axes[c] for c in cols)):
                for seed in self.seeds:
                    point: dict[str, Any] = {"controller": ctl, **dict(zip(cols, values)), "seed": seed}
                    runs.append(point)
        return runs

    def key(self, point: dict[str, Any]) -> tuple[str, ...]:
        """Resume key of a grid point (numbers) or of a sweep.csv row (their text)."""
        return tuple(v if isinstance(v := point.get(c), str) else fmt_value(v) for c in self.key_columns)

    def task(self, point: dict[str, Any]) -> dict[str, Any]:
        return {
            "scenario_text": self.scenario_text,
            "scenario_source": self.scenario_source,
            "point": point,
            "columns": self.columns,
            "axis_columns": self.axis_columns,
            "links": self.link_settings(point),
            "faults": point.get(FAULT_AXIS, NO_FAULT),
            "duration_s": self.duration_s,
            "noise_m": self.noise_m,
            "detect_noise_m": self.detect_noise_m,
            "disturbance_mps": self.disturbance_mps,
            "params": self.params,
        }


# --------------------------------------------------------------------------- one run

_SCENARIOS: dict[str, Any] = {}


def _options(task: dict[str, Any]) -> tuple[Any, Any]:
    """The scenario (parsed once per process) and the run options of one grid point."""
    from ..sim.scenario import loads
    from ..sim.world import RunOptions

    text = task["scenario_text"]
    sc = _SCENARIOS.get(text)
    if sc is None:
        sc = _SCENARIOS[text] = loads(text, task["scenario_source"])
    point = task["point"]
    opt = RunOptions(controller=point["controller"], duration_s=task["duration_s"], seed=point["seed"],
                     noise_m=task["noise_m"], detect_noise_m=task["detect_noise_m"],
                     disturbance_mps=task["disturbance_mps"], params=dict(task["params"]),
                     links=dict(task["links"]))  # fmt: skip
    if task.get("faults", NO_FAULT) != NO_FAULT:
        from ..sim.faults import parse_spec

        opt.faults = [parse_spec(s) for s in task["faults"].split(";")]
    return sc, opt


def run_one(task: dict[str, Any]) -> dict[str, str]:
    """Run one grid point (in a worker process or on a Dask worker): its sweep.csv row."""
    from ..sim.lockstep import Simulation
    from .metrics import metrics_of

    sim = Simulation(*_options(task))
    res = sim.run()
    m = metrics_of(res)
    m["frames_received"] = int(res.link["all"]["received"])
    m["crc_bad"] = int(res.link["all"]["crc_bad"])
    m["wall_s"] = res.wall_s
    point = task["point"]
    row = {"controller": point["controller"], "seed": str(point["seed"])}
    for c in task["axis_columns"]:
        row[c] = fmt_value(point.get(c))
    for c in METRICS:
        row[c] = _fmt_metric(m[c])
    if "recover_s" in task["columns"]:
        faults = [] if sim.faults is None else sim.faults.summary(res.t_s, res.E_true)
        row["recover_s"] = ";".join(_fmt_metric(f["recover_s"]) for f in faults)
    return {c: row[c] for c in task["columns"]}


def warm_up(tasks: Sequence[dict[str, Any]]) -> None:
    """Get this process ready to run ``tasks``: import what :func:`run_one` needs, parse the
    scenario, and load the compiled kernels of every kind of run among them
    (``sitl.sim.lockstep.load_kernels``: one scratch run per kind, nothing of it kept; every
    run is a pure function of its task, tests/sitl/test_sweep.py)."""
    from ..sim.lockstep import load_kernels
    from . import metrics  # noqa: F401 - what run_one imports

    for t in _one_per_kind(tasks):
        load_kernels(*_options(t))


def _one_per_kind(tasks: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """A task of each kind of run (the same kernels): controller, which link settings are on
    (not their values), faults."""
    from ..sim.lockstep import links_on

    first: dict[tuple, dict[str, Any]] = {}
    for t in tasks:
        first.setdefault((t["point"]["controller"], links_on(t["links"]), t.get("faults", NO_FAULT)), t)
    return list(first.values())


def _worker_init(warm: Sequence[dict[str, Any]] | None = None) -> None:
    # Ctrl-C goes to the whole process group: the parent handles it (keeps the rows,
    # stops the pool); a worker dying mid-task would only add a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if warm:  # a worker not forked from a warm parent (spawn, forkserver) warms itself
        warm_up(warm)


# --------------------------------------------------------------------------- progress


class Progress:
    """A plain-text progress bar on a stream (a redrawn line on a terminal, else a line per ~5%)."""

    def __init__(self, total: int, done: int = 0, stream: io.TextIOBase | None = None, width: int = 30) -> None:
        self.total, self.done, self.width = total, done, width
        self.stream = stream if stream is not None else sys.stderr
        self.start_done = done
        self.t0 = time.monotonic()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_pct = -1
        self._draw(force=True)

    def _line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        fill = round(frac * self.width)
        bar = "#" * fill + "." * (self.width - fill)
        rate = ""
        ran = self.done - self.start_done
        el = time.monotonic() - self.t0
        if ran > 0 and el > 0:
            per = el / ran
            eta = per * (self.total - self.done)
            rate = f", {60.0 / per:.1f} runs/min, eta {_hms(eta)}"
        return f"sweep [{bar}] {self.done}/{self.total} runs{rate}"

    def _draw(self, force: bool = False) -> None:
        if self.tty:
            self.stream.write("\r" + self._line())
        else:
            pct = int(100 * self.done / self.total) if self.total else 100
            if not (force or pct // 5 > self._last_pct // 5 or self.done == self.total):
                return
            self._last_pct = pct
            self.stream.write(self._line() + "\n")
        self.stream.flush()

    def update(self, n: int = 1) -> None:
        self.done += n
        self._draw()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _hms(s: float) -> str:
    s = round(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


# --------------------------------------------------------------------------- files


def _read_rows(path: pathlib.Path, columns: list[str]) -> list[dict[str, str]]:
    """Rows of an existing sweep.csv; a torn last line (killed mid-write) is cut off."""
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        with open(path, "r+b") as f:
            f.truncate(cut)
        data = data[:cut]
    if not data:
        return []
    reader = csv.reader(io.StringIO(data.decode("utf-8")))
    header = next(reader, None)
    if header != columns:
        raise SweepError(f"{path}: its columns differ from this sweep's; use another --out or remove it")
    return [dict(zip(columns, r)) for r in reader if len(r) == len(columns)]


def _first_difference(old: dict[str, Any], new: dict[str, Any]) -> str:
    for k in sorted(set(old) | set(new)):
        if old.get(k) != new.get(k):
            a, b = json.dumps(old.get(k)), json.dumps(new.get(k))
            if len(a) > 40:
                a = a[:37] + "..."
            if len(b) > 40:
                b = b[:37] + "..."
            return f"{k}: {a} there, {b} here"
    return "?"


def prepare_dir(out: pathlib.Path, spec: SweepSpec) -> list[dict[str, str]]:
    """Create or check DIR; return the rows already done (resume)."""
    params = spec.parameters()
    jpath, cpath = out / "sweep.json", out / "sweep.csv"
    out.mkdir(parents=True, exist_ok=True)
    if jpath.exists():
        try:
            old = json.loads(jpath.read_text())
        except (OSError, ValueError):
            raise SweepError(f"{jpath}: unreadable; use another --out or remove it") from None
        if old != params:
            raise SweepError(
                f"{out} holds a different sweep ({_first_difference(old, params)}); "
                "use another --out or remove it"
            )
    elif cpath.exists():
        raise SweepError(f"{cpath} exists without sweep.json; use another --out or remove it")
    else:
        tmp = jpath.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(params, indent=2) + "\n")
        os.replace(tmp, jpath)
    return _read_rows(cpath, spec.columns) if cpath.exists() else []


# --------------------------------------------------------------------------- run


@dataclass
class SweepResult:
    out: pathlib.Path
    rows: list[dict[str, str]]
    ran: int
    skipped: int
    wall_s: float
    figures: list[pathlib.Path]

    @property
    def runs_per_min(self) -> float:
        return 60.0 * self.ran / self.wall_s if self.wall_s > 0 and self.ran else 0.0


def _local(tasks: Sequence[dict], workers: int) -> Iterable[dict[str, str]]:
    """Rows as the worker processes finish them. Forked workers start warm: this process warms
    up once (:func:`warm_up`) and freezes its heap (``gc.freeze``), so no worker loads the
    kernels again or has its collector walk, and so copy, the pages it inherited."""
    forked = multiprocessing.get_start_method() == "fork"
    if forked:
        warm_up(tasks)
        gc.freeze()
    try:  # with fork, the pool starts every worker at the first submit
        warm = None if forked else _one_per_kind(tasks)
        ex = ProcessPoolExecutor(max_workers=workers, initializer=_worker_init, initargs=(warm,))
        pending = {ex.submit(run_one, t) for t in tasks}
    finally:
        if forked:
            gc.unfreeze()  # the workers have their copy of the frozen heap; here it thaws
    try:
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut.result()
    finally:
        if pending:  # interrupted or failed: stop the workers now, keep what was written
            # Terminating breaks the pool, which fails every pending future itself;
            # cancelling them first would race with that in the pool's manager thread.
            for p in list((getattr(ex, "_processes", None) or {}).values()):
                p.terminate()
            ex.shutdown(wait=False)
        else:
            ex.shutdown(wait=True)


def _dask(tasks: Sequence[dict], address: str, timeout_s: float | None = None,
          connect_s: float = 10.0) -> Iterable[dict[str, str]]:  # fmt: skip
    """Connect now (a bad address is an error before anything starts); rows as they finish."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise SweepError("--dask needs the optional dependency: pip install 'swarmcov[dask]'") from None
    try:
        client = Client(address, timeout=f"{connect_s}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        raise SweepError(f"--dask {address}: cannot reach the scheduler ({e.__class__.__name__})") from None

    def rows() -> Iterable[dict[str, str]]:
        futs = []
        try:
            futs = [client.submit(run_one, t, pure=False) for t in tasks]
            for fut in as_completed(futs, loop=client.loop, timeout=timeout_s):
                yield fut.result()
        finally:
            left = [f for f in futs if not f.done()]
            if left:
                client.cancel(left)
            client.close()

    return rows()


def run_sweep(
    spec: SweepSpec,
    out: pathlib.Path,
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool | io.TextIOBase = True,
    figures: bool = True,
    on_row: Callable[[dict[str, str]], None] | None = None,
    dask_timeout_s: float | None = None,
) -> SweepResult:
    """Run (or resume) a sweep into ``out``. Rows are appended as they finish.

    ``workers``: local processes (default: one per CPU). ``dask_address``: a Dask
    scheduler instead (``dask_timeout_s`` bounds the wait for all runs).
    """
    out = pathlib.Path(out)
    done_rows = prepare_dir(out, spec)
    grid = spec.grid()
    done = {spec.key(r) for r in done_rows}
    todo = [p for p in grid if spec.key(p) not in done]
    kept = [r for r in done_rows if spec.key(r) in {spec.key(p) for p in grid}]
    skipped = len(grid) - len(todo)
    cpath = out / "sweep.csv"
    source: Iterable[dict[str, str]] = ()
    if todo:
        tasks = [spec.task(p) for p in todo]
        if dask_address:
            source = _dask(tasks, dask_address, dask_timeout_s)
        else:
            n = workers or os.cpu_count() or 1
            source = _local(tasks, max(1, min(n, len(tasks))))
    bar = None
    if progress:
        bar = Progress(len(grid), skipped, None if progress is True else progress)
    t0 = time.perf_counter()
    ran = 0
    new_file = not cpath.exists() or cpath.stat().st_size == 0
    with open(cpath, "a", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=spec.columns, lineterminator="\n")
        if new_file:
            w.writeheader()
            f.flush()
        if todo:
            try:
                for row in source:
                    w.writerow(row)
                    f.flush()
                    kept.append(row)
                    ran += 1
                    if bar is not None:
                        bar.update()
                    if on_row is not None:
                        on_row(row)
            finally:
                close = getattr(source, "close", None)
                if close is not None:
                    close()
                if bar is not None:
                    bar.close()
        elif bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    # Complete: the file in grid order (atomically), then the figures.
    order = {spec.key(p): i for i, p in enumerate(grid)}
    kept.sort(key=lambda r: order[spec.key(r)])
    tmp = cpath.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=spec.columns, lineterminator="\n")
        w.writeheader()
        w.writerows(kept)
    os.replace(tmp, cpath)
    figs = plot_sweep(out / "figures", spec, kept) if figures else []
    return SweepResult(out, kept, ran, skipped, wall, figs)


# --------------------------------------------------------------------------- figures


def plot_sweep(fig_dir: pathlib.Path, spec: SweepSpec, rows: Sequence[dict[str, str]]) -> list[pathlib.Path]:
    """E_true (mean of the last half) against each swept axis with two or more values.

    One line per controller, mean ± standard deviation over seeds (band). With other
    axes swept too, one panel per combination of their values (at most 6; beyond
    that the other axes are held at their first value).
    """
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    axes = [c for c in spec.axis_columns if len(spec.axes.get(c, [])) >= 2 and c != FAULT_AXIS]
    paths = []
    fig_dir.mkdir(parents=True, exist_ok=True)
    for axis in axes:
        others = [c for c in axes if c != axis]
        combos = list(itertools.product(*(spec.axes[c] for c in others)))
        if len(combos) > 6:
            combos = [tuple(spec.axes[c][0] for c in others)]
        ncol = min(3, len(combos))
        nrow = math.ceil(len(combos) / ncol)
        fig = Figure(figsize=(4.2 * ncol, 3.4 * nrow), dpi=100)
        FigureCanvasAgg(fig)
        xs = spec.axes[axis]
        for pi, combo in enumerate(combos):
            ax = fig.add_subplot(nrow, ncol, pi + 1)
            fixed = {c: fmt_value(v) for c, v in zip(others, combo)}
            for ctl in spec.controllers:
                mean, lo, hi = [], [], []
                for x in xs:
                    vals = [float(r["E_mean_last_half"]) for r in rows
                            if r["controller"] == ctl and r[axis] == fmt_value(x)
                            and all(r[c] == v for c, v in fixed.items()) and r["E_mean_last_half"]]  # fmt: skip
                    if vals:
                        m, s = float(np.mean(vals)), float(np.std(vals))
                        mean.append(m)
                        lo.append(max(m - s, 1e-12))
                        hi.append(m + s)
                    else:
                        mean.append(np.nan)
                        lo.append(np.nan)
                        hi.append(np.nan)
                (line,) = ax.plot(xs, mean, marker="o", label=ctl)
                ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
            ax.set_yscale("log")
            ax.set_xlabel(axis)
            ax.set_ylabel("E_true, mean of last half")
            title = ", ".join(f"{c}={v}" for c, v in fixed.items())
            ax.set_title(title or f"{spec.scenario_name.upper()}", fontsize=9)
            ax.grid(True, which="both", alpha=0.3)
            if pi == 0:
                ax.legend(fontsize=8)
        fig.suptitle(f"{spec.scenario_name.upper()}: E_true against {axis} "
                     f"(mean ± std over {len(spec.seeds)} seeds)", fontsize=10)  # fmt: skip
        fig.tight_layout()
        path = fig_dir / f"E_vs_{axis}.png"
        fig.savefig(path, format="png")
        paths.append(path)
    return paths


# --------------------------------------------------------------------------- building


def build_spec(
    scenario: str,
    controllers: Sequence[str] | None,
    axes: dict[str, list[float]],
    seeds: int,
    seed0: int | None = None,
    duration_s: float | None = None,
    fixed_links: dict[str, Any] | None = None,
    noise_m: float | None = None,
    detect_noise_m: float | None = None,
    disturbance_mps: float | None = None,
    params: dict[str, float] | None = None,
) -> SweepSpec:
    """Validate everything a sweep needs before a single run starts (one-line errors)."""
    from firmware.control import MODE_NAMES, available_controllers
    from firmware.params import ParamTable

    from ..sim.scenario import loads, read_text

    text, shown = read_text(scenario)
    sc = loads(text, shown)
    ctls = list(controllers) if controllers else [sc.controller]
    known = available_controllers()
    for c in ctls:
        if c not in known:
            raise ScenarioError(f"unknown controller '{c}' (available: {', '.join(known)})")
    if len(set(ctls)) != len(ctls):
        raise ScenarioError(f"--controller: repeated controller in {','.join(ctls)}")
    if not isinstance(seeds, int) or seeds < 1:
        raise ScenarioError(f"--seeds must be a whole number >= 1, got {seeds}")
    base = sc.seed if seed0 is None else seed0
    dur = sc.duration_s if duration_s is None else duration_s
    if not (dur > 0 and math.isfinite(dur)):
        raise ScenarioError(f"duration must be a positive number of seconds, got {dur}")
    for name, v in (("noise", noise_m), ("detect-noise", detect_noise_m), ("disturbance", disturbance_mps)):
        if v is not None and not (v >= 0 and math.isfinite(v)):
            raise ScenarioError(f"{name} must be a finite number >= 0, got {v}")
    fixed = dict(fixed_links or {})
    if "ge" in fixed and "loss" in axes:
        raise ScenarioError("--loss and --ge are exclusive (netem has one loss model)")
    if FAULT_AXIS in axes:  # fault specs, ';' between the faults of one run; "none": no fault
        from ..sim.faults import FaultPlan, parse_spec

        for v in axes[FAULT_AXIS]:
            if v != NO_FAULT:
                FaultPlan([parse_spec(s) for s in v.split(";")], len(sc.robots))
    unknown = [c for c in axes if c not in _FIELD_OF and c != FAULT_AXIS]
    if unknown:
        raise ScenarioError(f"unknown sweep axis '{unknown[0]}'")
    prm = dict(params or {})
    for c in ctls:  # firmware parameters, as each controller's runs will see them
        ParamTable({**sc.params, **prm, "CTL_MODE": MODE_NAMES.index(c)})
    spec = SweepSpec(
        scenario_text=text, scenario_source=shown, scenario_name=sc.name, controllers=ctls,
        axes={c: list(axes[c]) for c in axes}, seeds=list(range(base, base + seeds)), duration_s=float(dur),
        fixed_links=fixed, noise_m=noise_m, detect_noise_m=detect_noise_m, disturbance_mps=disturbance_mps,
        params=prm,
    )  # fmt: skip
    # Every link of every grid point resolves (e.g. reorder needs a latency > 0 at each point).
    cols = [c for c in spec.axis_columns if c in spec.axes]
    for values in itertools.product(*(spec.axes[c] for c in cols)):
        sc.link_plan.check(spec.link_settings(dict(zip(cols, values))))
    return spec
