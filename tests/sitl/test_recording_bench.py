"""python -m sitl.app.recording_bench: the recording's cost, from runs with and without it."""

from __future__ import annotations

import json

from sitl.app import recording_bench


def test_it_reports_both_real_time_factors_and_their_ratio(capsys):
    # Given a short 9R3I run, once with the recording and once without (new processes)
    # When the bench measures it
    assert recording_bench.main(["9r3i", "--runs", "1", "--duration", "0.3"]) == 0
    out = json.loads(capsys.readouterr().out)
    # Then it reports each run's factor, and the ratio and share are those of the medians
    assert out["scenario"] == "9r3i" and out["runs"] == 1
    m, n = out["realtime_factor_mcap"][0], out["realtime_factor_no_mcap"][0]
    assert m > 0 and n > 0
    assert out["ratio"] == round(m / n, 3) and out["mcap_share"] == round(1 - m / n, 3)


def test_an_unknown_scenario_is_one_line_and_exit_status_2(capsys):
    # Given a scenario that does not exist
    # When the bench is asked to measure it
    rc = recording_bench.main(["no-such-scenario", "--runs", "1"])
    # Then it says so in one line on stderr and exits 2, printing nothing else
    err = capsys.readouterr()
    assert rc == 2 and err.out == ""
    assert err.err.count("\n") == 1 and "unknown scenario" in err.err
