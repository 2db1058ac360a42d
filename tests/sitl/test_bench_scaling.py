"""The scaling table's phase timers put the time where it is spent."""

from __future__ import annotations

import time

import pytest

from protocol.link import PerfectLink
from sitl.app.bench import PHASES, scaling_figure, scaling_row
from sitl.sim.lockstep import Simulation
from sitl.sim.world import RunOptions
from sitl.sim.scenario import load


class _SlowLink(PerfectLink):
    """A perfect link that burns 1 ms of wall time per frame (a stand-in for a costly model)."""

    def transmit(self, t_us, frame, distance_m):
        end = time.perf_counter_ns() + 1_000_000
        while time.perf_counter_ns() < end:
            pass
        return [(t_us, frame)]


def test_time_spent_in_link_models_is_charged_to_the_network():
    # Given 5R1I whose every link costs 1 ms per frame (some 180 ms of links in 0.2 s, against
    # a few ms of firmware)
    Simulation(load("5r1i"), RunOptions(duration_s=0.05)).run()  # kernels compiled and loaded first
    sim = Simulation(load("5r1i"), RunOptions(duration_s=0.2, link_factory=lambda a, b, rng: _SlowLink()))
    res = sim.run()
    ph = res.phases_s
    # Then the phases cover the wall time, and the network holds most of it
    assert set(ph) == set(PHASES)
    assert sum(ph.values()) == pytest.approx(res.wall_s, rel=0.05)
    assert ph["network"] > 0.6 * res.wall_s
    assert ph["firmware"] < 0.3 * res.wall_s


def test_a_scaling_row_and_its_figure(tmp_path):
    # Given one row of the table for 25R4I over half a second
    row = scaling_row("25r4i", 0.5)
    # Then it is consistent: µs per robot-tick from wall time, shares summing to one
    assert row["robots"] == 25 and row["sim_s"] == 0.5
    assert row["robot_tick_us"] == pytest.approx(row["wall_s"] / (50 * 25) * 1e6, rel=1e-3)
    # (the factor is printed to two decimals: within half a unit of the last one)
    assert row["realtime_factor"] == pytest.approx(0.5 / row["wall_s"], rel=1e-3, abs=0.005)
    assert sum(row["share"].values()) == pytest.approx(1.0, abs=0.01)
    # and the figure is a PNG
    png = scaling_figure([row, dict(row, robots=100)], tmp_path / "scaling.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_documented_scaling_table_is_generated_from_the_committed_bench_result():
    # Given the committed `swarmcov bench --json` result and the page that shows it
    import json
    import pathlib

    from sitl.app.bench import TABLE_BEGIN, TABLE_END, replace_table, scaling_markdown

    root = pathlib.Path(__file__).resolve().parents[2]
    res = json.loads((root / "docs" / "bench.json").read_text())
    page = (root / "docs" / "performance.md").read_text()
    # Then the table on the page is exactly what the generator makes of it
    assert TABLE_BEGIN in page and TABLE_END in page
    assert replace_table(page, scaling_markdown(res)) == page
    assert [r["robots"] for r in res["scaling"]] == [9, 25, 100, 250]
    assert set(res["sitl_realtime_factor"]) >= {"9r3i", "25r4i", "100r2i", "250r4i"}


def _committed() -> tuple[dict, str]:
    import json
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[2]
    return json.loads((root / "docs" / "bench.json").read_text()), (root / "docs" / "performance.md").read_text()


def test_the_documented_control_step_table_is_generated_from_the_committed_bench_result():
    # Given the committed `swarmcov bench --json` result and the page that shows it
    from sitl.app.bench import STEPS_BEGIN, STEPS_END, control_step_markdown, replace_block, rewrite_page

    res, page = _committed()
    # Then the control-step table on the page is exactly what the generator makes of it
    assert STEPS_BEGIN in page and STEPS_END in page
    assert replace_block(page, control_step_markdown(res), STEPS_BEGIN, STEPS_END) == page
    # and so is the whole page (both tables)
    assert rewrite_page(page, res) == page


def test_the_control_step_table_shows_the_measured_figures_and_judges_them():
    # Given the committed result, with Lloyd's step at 12.5 µs, 9R3I at 250x, 100R2I at 15x, 250R4I at 6x
    import copy

    from sitl.app.bench import control_step_markdown

    res, _ = _committed()
    res = copy.deepcopy(res)
    res["control_step_us"]["lloyd"] = 12.5
    res["sitl_realtime_factor"]["9r3i"] = 250.0
    res["sitl_realtime_factor"]["100r2i"] = 15.0  # one of the pair under its target, one over
    res["sitl_realtime_factor"]["250r4i"] = 6.0
    rows = {ln.split(" | ")[0]: ln for ln in control_step_markdown(res).splitlines() if ln.startswith("| ")}
    # Then each row carries its figure and the verdict against its target
    assert rows["| Lloyd control step (node task, median)"].endswith("| 12.5 µs | ≤ 10 µs (not met) |")
    assert rows["| 9R3I lockstep with all MAVLink traffic"].endswith("| 250.0× | ≥ 200× (met) |")
    assert rows["| 100R2I / 250R4I lockstep"].endswith("| 15.0× / 6.0× | ≥ 20× / ≥ 5× (not met / met) |")
    sweep = next(v for k, v in rows.items() if k.startswith("| sweep throughput"))
    assert f"| {res['sweep_runs_per_min']:.0f} runs/min |" in sweep
    # and the longer sweep, when measured, is a row of its own with its figure and no verdict
    res["sweep_steady_runs_per_min"], res["sweep_steady_runs"] = 2750.4, 64
    longer = [ln for ln in control_step_markdown(res).splitlines() if "with 64 runs" in ln]
    assert len(longer) == 1 and longer[0].endswith("| 2750 runs/min | |")


def test_markdown_from_into_rewrites_both_tables(tmp_path):
    # Given a page with stale contents in both generated blocks
    from sitl.app.bench import STEPS_BEGIN, STEPS_END, TABLE_BEGIN, TABLE_END
    from sitl.app.cli import main

    res, page = _committed()
    stale = tmp_path / "p.md"
    stale.write_text(f"# p\n{TABLE_BEGIN}\nold\n{TABLE_END}\ntext\n{STEPS_BEGIN}\nold\n{STEPS_END}\n")
    root = __import__("pathlib").Path(__file__).resolve().parents[2]
    # When the tables are generated into it
    assert main(["bench", "--markdown-from", str(root / "docs" / "bench.json"), "--into", str(stale)]) == 0
    # Then neither stale block is left, and each holds its table
    out = stale.read_text()
    assert "old" not in out
    assert "| 9 | 9r3i |" in out and "| Lloyd control step (node task, median) |" in out


def test_markdown_from_a_bad_file_is_one_line_and_exit_2(capsys, tmp_path):
    from sitl.app.cli import main

    bad = tmp_path / "b.json"
    bad.write_text("{}")
    assert main(["bench", "--markdown-from", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a swarmcov bench --json result" in err[0]


def test_the_receive_timer_replays_every_datagram_the_robots_heard():
    # Given the datagrams each robot of 5R1I receives in 0.2 s, counted robot by robot
    from sitl.app.timing import receive_us

    sim = Simulation(load("5r1i"), RunOptions(duration_s=0.2, batch=False))
    heard = [0] * sim.n
    for i, nd in enumerate(sim.nodes):
        def spy(t_us, data, i=i, recv=nd.radio_in):
            heard[i] += 1
            recv(t_us, data)

        nd.radio_in = spy
    sim.run()
    # When the receive timer replays that run (one pass, one repeat)
    res = receive_us("5r1i", 0.2, passes=1, reps=1)
    # Then it replayed robot 1's datagrams one by one and all five robots' in batches, each at a
    # finite cost
    assert res["radio_in_datagrams"] == heard[0] > 10 and res["radio_in_bytes_mean"] > 36
    assert res["batched_datagrams"] == sum(heard)
    assert 0 < res["radio_in_us"] < 1e4 and 0 < res["batched_us"] < 1e4
