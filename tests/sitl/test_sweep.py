"""``swarmcov sweep``: the grid, sweep.csv, resume after an interruption, refusal to mix, Dask."""

from __future__ import annotations

import csv
import io
import json
import time

import numpy as np
import pytest

from sitl.app.bench import sweep_runs_per_min
from sitl.app.cli import main
from sitl.sim.lockstep import Simulation
from sitl.sim.world import RunOptions
from sitl.app.runner import metrics_of
from sitl.sim.scenario import load
from sitl.app.sweep import build_spec, run_sweep
from tests.figcheck import capture_figures, image

REQUIRED = ("controller", "loss", "latency_ms", "seed", "E_final", "E_mean_last_half", "t_5pct_s",
            "loss_measured")  # fmt: skip
DUR = 1.0


def _rows(path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="") as f:
        r = csv.reader(f)
        header = next(r)
        return header, [dict(zip(header, row)) for row in r]


def _key(r: dict[str, str]) -> tuple:
    return (r["controller"], r["loss"], r["latency_ms"], r.get("duplicate"), r["seed"])


def _one_line_error(capsys, argv) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("swarmcov: error:"), err
    return lines[0]


def test_sweep_command_writes_csv_figures_and_progress(tmp_path, capsys, monkeypatch):
    figs = capture_figures(monkeypatch)
    out = tmp_path / "sw"
    argv = ["sweep", "5r1i", "--controller", "lloyd,scat", "--loss", "0,0.3", "--latency", "0,100",
            "--duplicate", "0.05", "--seeds", "2", "--duration", str(DUR), "--workers", "2", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert "16/16 runs" in cap.err and "sweep [" in cap.err  # plain-text progress bar on stderr
    header, rows = _rows(out / "sweep.csv")
    for col in REQUIRED:
        assert col in header
    assert "duplicate" in header  # one column per other swept value
    assert header[:5] == ["controller", "loss", "latency_ms", "duplicate", "seed"]
    assert len(rows) == 2 * 2 * 2 * 2 and len({_key(r) for r in rows}) == len(rows)
    assert {r["controller"] for r in rows} == {"lloyd", "scat"}
    assert {r["seed"] for r in rows} == {"1", "2"}
    for r in rows:
        assert float(r["E_final"]) > 0 and float(r["E_mean_last_half"]) > 0
        assert r["t_5pct_s"] == "" or 0 <= float(r["t_5pct_s"]) <= DUR
        lm = float(r["loss_measured"])
        assert lm == 0.0 if r["loss"] == "0" else 0.1 < lm < 0.5
    # latency is visible in the numbers: fewer frames are in by the end of the run
    rx = {(r["controller"], r["latency_ms"]): int(r["frames_received"]) for r in rows if r["loss"] == "0"}
    assert rx[("lloyd", "100")] < rx[("lloyd", "0")]
    params = json.loads((out / "sweep.json").read_text())
    assert params["axes"] == {"loss": [0.0, 0.3], "latency_ms": [0.0, 100.0], "duplicate": [0.05]}
    # One figure per swept axis; each panel holds the other axis fixed and draws, per
    # controller, the mean over seeds of E_mean_last_half of the rows it stands for
    for axis in ("loss", "latency_ms"):
        image(out / "figures" / f"E_vs_{axis}.png")
    assert len(figs) == 2
    for fig, axis, other in ((figs[0], "loss", "latency_ms"), (figs[1], "latency_ms", "loss")):
        assert len(fig.axes) == 2
        for ax in fig.axes:
            fixed = ax.get_title().split("=")[1]
            lines = {ln.get_label(): ln.get_ydata() for ln in ax.get_lines()}
            assert set(lines) == {"lloyd", "scat"}
            for ctl, ys in lines.items():
                want = [np.mean([float(r["E_mean_last_half"]) for r in rows if r["controller"] == ctl
                                 and r[other] == fixed and float(r[axis]) == x])
                        for x in params["axes"][axis]]  # fmt: skip
                assert ys == pytest.approx(want, rel=1e-12)
    assert not (out / "figures" / "E_vs_duplicate.png").exists()  # one value: nothing to plot
    # a row is the run it names: same numbers as one simulation with those settings
    r = next(r for r in rows if r["controller"] == "scat" and r["loss"] == "0.3" and r["latency_ms"] == "100"
             and r["seed"] == "2")  # fmt: skip
    res = Simulation(load("5r1i"), RunOptions(controller="scat", duration_s=DUR, seed=2,
                                              links={"loss": 0.3, "delay_ms": 100.0, "duplicate": 0.05})).run()  # fmt: skip
    assert float(r["E_final"]) == pytest.approx(metrics_of(res)["E_final"], rel=1e-8)
    # re-running the finished command runs nothing and keeps the file as it was
    before = (out / "sweep.csv").read_bytes()
    assert main(argv + ["--quiet"]) == 0
    assert "0 run now, 16 already there" in capsys.readouterr().out
    assert (out / "sweep.csv").read_bytes() == before


def test_an_interrupted_sweep_keeps_its_rows_and_resumes(tmp_path):
    spec = build_spec("5r1i", ["lloyd"], {"loss": [0.0, 0.2, 0.4]}, seeds=2, duration_s=DUR)
    out = tmp_path / "sw"
    seen = []

    def stop_after_two(row):
        seen.append(row)
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, workers=1, progress=False, figures=False, on_row=stop_after_two)
    header, rows = _rows(out / "sweep.csv")
    assert len(rows) == 2  # what finished is on disk
    # a run killed mid-write leaves a torn last line: it is cut off, not read as a row
    with open(out / "sweep.csv", "a") as f:
        f.write("lloyd,0.4,,2,1.2")
    res = run_sweep(spec, out, workers=2, progress=False, figures=False)
    assert res.skipped == 2 and res.ran == 4
    _header, rows = _rows(out / "sweep.csv")
    keys = [_key(r) for r in rows]
    assert len(keys) == 6 and len(set(keys)) == 6  # every row once
    assert {(r["loss"], r["seed"]) for r in rows} == {(lo, s) for lo in ("0", "0.2", "0.4") for s in ("1", "2")}
    assert all(r["E_final"] for r in rows)
    # in grid order once complete
    assert [(r["loss"], r["seed"]) for r in rows] == [(lo, s) for lo in ("0", "0.2", "0.4") for s in ("1", "2")]


def test_resuming_into_a_different_sweep_is_refused(tmp_path, capsys):
    out = tmp_path / "sw"
    base = ["sweep", "5r1i", "--loss", "0,0.1", "--duration", "0.3", "--workers", "1", "--quiet",
            "--no-figures", "--out", str(out)]  # fmt: skip
    assert main(base) == 0
    capsys.readouterr()
    before = (out / "sweep.csv").read_bytes()
    msg = _one_line_error(capsys, [*base[:-2], "--duration", "0.4", "--out", str(out)])
    assert "holds a different sweep (duration_s: 0.3 there, 0.4 here)" in msg
    msg = _one_line_error(capsys, ["sweep", "5r1i", "--loss", "0,0.2", "--duration", "0.3", "--out", str(out)])
    assert "holds a different sweep (axes" in msg
    assert (out / "sweep.csv").read_bytes() == before  # untouched


@pytest.mark.parametrize(
    "extra, where",
    [
        (["--controller", "lloyd,pid"], "unknown controller 'pid' (available: lloyd, scat, rafc)"),
        (["--loss", "0,2"], "argument --loss: loss must be in [0, 1]"),
        (["--loss", "0,,1"], "argument --loss: expected a comma-separated list"),
        (["--reorder", "0.1", "--latency", "0,50"], "reorder needs delay_ms > 0"),
        (["--seeds", "0"], "argument --seeds"),
        (["--param", "CTL_VMAX=99999"], "CTL_VMAX"),
    ],
)
def test_bad_sweep_input_is_one_line(capsys, tmp_path, extra, where):
    assert where in _one_line_error(capsys, ["sweep", "5r1i", "--out", str(tmp_path / "o"), *extra])
    assert not (tmp_path / "o").exists()


@pytest.mark.realtime  # a Dask cluster on loopback TCP
def test_dask_path_on_a_local_cluster_gives_the_local_rows(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = build_spec("5r1i", ["lloyd"], {"loss": [0.0, 0.3]}, seeds=1, duration_s=DUR)
    local = run_sweep(spec, tmp_path / "local", workers=1, progress=False, figures=False)
    t0 = time.monotonic()
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp://",
                                  host="127.0.0.1", dashboard_address=None) as cluster:  # fmt: skip
        res = run_sweep(spec, tmp_path / "dask", dask_address=cluster.scheduler_address, progress=False,
                        figures=False, dask_timeout_s=120)  # fmt: skip
    assert time.monotonic() - t0 < 120
    assert res.ran == 2
    strip = [{k: v for k, v in r.items() if k != "wall_s"} for r in local.rows]
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in res.rows] == strip


@pytest.mark.realtime  # a Dask cluster on loopback TCP
def test_dask_address_that_nobody_serves_is_one_line(capsys, tmp_path):
    pytest.importorskip("distributed")
    argv = ["sweep", "5r1i", "--duration", "0.2", "--dask", "tcp://127.0.0.1:9", "--out", str(tmp_path / "o")]
    import sitl.app.sweep as sw

    orig = sw._dask

    def quick(tasks, address, timeout_s=None, connect_s=10.0):
        return orig(tasks, address, timeout_s, connect_s=1.0)

    sw._dask = quick
    try:
        assert "cannot reach the scheduler" in _one_line_error(capsys, argv)
    finally:
        sw._dask = orig


def test_bench_reports_sweep_throughput():
    rate, runs, workers = sweep_runs_per_min("5r1i", 0.2, workers=1)
    assert runs == 4 and workers == 1 and rate > 0


def test_progress_bar_is_plain_text():
    from sitl.app.sweep import Progress

    buf = io.StringIO()
    p = Progress(4, 1, buf)
    for _ in range(3):
        p.update()
    p.close()
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("sweep [") and "1/4 runs" in lines[0]
    assert "4/4 runs" in lines[-1] and "runs/min" in lines[-1]


# One worker process runs many grid points in turn (warm-up first); whatever it keeps from
# run to run (parsed scenario, loaded kernels, reused construction) must not reach a run's
# numbers or bytes. The script runs the given tasks in one process and prints the last one's
# sweep row and, for the same point written as ``swarmcov run`` writes it, its files' digests.
_WORKER_SCRIPT = r"""
import hashlib, json, pathlib, sys
from sitl.app import sweep
from sitl.sim.lockstep import Simulation
from sitl.sim.scenario import load
from sitl.sim.world import RunOptions
tasks, out = json.loads(sys.argv[1]), pathlib.Path(sys.argv[2])
if len(tasks) > 1:
    sweep.warm_up(tasks)
for t in tasks[:-1]:
    sweep.run_one(t)
row = sweep.run_one(tasks[-1])
p = tasks[-1]["point"]
opt = RunOptions(controller=p["controller"], duration_s=tasks[-1]["duration_s"], seed=p["seed"],
                 links=dict(tasks[-1]["links"]), out_dir=out, tlog_zero_time=True)
Simulation(load("9r3i"), opt).run()
files = {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted(out.iterdir())}
print(json.dumps({"row": {k: v for k, v in row.items() if k != "wall_s"}, "files": files}))
"""


def _in_one_worker(tasks: list[dict], out) -> dict:
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", _WORKER_SCRIPT, json.dumps(tasks), str(out)],
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(res.stdout.splitlines()[-1])


def test_a_run_after_other_runs_in_one_worker_matches_the_run_alone(tmp_path):
    # Given grid points of other controllers, link settings, seeds and a fault, and one point X
    axes = {"loss": [0.0, 0.1], "fault": ["none", "death:2@0.3"]}
    spec = build_spec("9r3i", ["scat", "rafc", "lloyd"], axes, seeds=2, duration_s=0.6)
    grid = [spec.task(p) for p in spec.grid()]
    x = next(t for t in grid if t["point"] == {"controller": "lloyd", "loss": 0.1, "fault": "none",
                                               "seed": spec.seeds[1]})  # fmt: skip
    others = [t for t in grid if t is not x]
    # When X runs in a fresh process, and in a worker that warmed up and ran the others first
    alone = _in_one_worker([x], tmp_path / "alone")
    after = _in_one_worker([*others, x], tmp_path / "after")
    # Then its sweep row (all but the wall time) and the files of the same run are identical
    assert alone["row"] == after["row"]
    assert float(alone["row"]["frames_received"]) > 0
    assert set(alone["files"]) >= {"telemetry.tlog", "coverage.csv", "truth.csv"}
    assert alone["files"] == after["files"]

