"""GroundStation.sample: its E_reported, count and CSV rows are what the dict and csv.writer
give, byte for byte (the sample path builds neither)."""

from __future__ import annotations

import csv
import io
import pathlib

import numpy as np
import pytest

from groundstation.hear import reported_sum
from groundstation.station import COVERAGE_COLUMNS, TRUTH_COLUMNS, GroundStation, Mission

SQUARE = np.array([(-2.5, -2.5), (2.5, -2.5), (2.5, 2.5), (-2.5, 2.5)])


def _reports(rng: np.random.Generator, cov: np.ndarray) -> None:
    """Random last reports: some sysids valid, some rejected (flag 0 with a stale value)."""
    cov[:] = 0.0
    ids = rng.choice(np.arange(1, 251), int(rng.integers(0, 60)), replace=False)
    cov[ids, 0] = rng.uniform(0.0, 3.0, len(ids)) * 10.0 ** rng.integers(-8, 3, len(ids))
    cov[ids, 1] = 1.0
    stale = ids[rng.random(len(ids)) < 0.3]
    cov[stale, 1] = 0.0


def test_reported_sum_is_the_dicts_sum_and_length_bit_for_bit() -> None:
    # Given a station and many random states of its last reports
    gs = GroundStation(Mission(SQUARE))
    rng = np.random.default_rng(3)
    for _ in range(300):
        _reports(rng, gs._hs.cov)
        # When the sample path sums them, Then it has the bits of sum() over reported_E, and its size
        rep = gs.reported_E
        total, n = reported_sum(gs._hs.cov)
        assert np.float64(total).tobytes() == np.float64(float(sum(rep.values()))).tobytes()
        assert n == len(rep)
        assert np.float64(gs.E_reported()).tobytes() == np.float64(total).tobytes()


def _csv_rows(t_s: float, E: float, E_rep: float, n: int, robots: np.ndarray,
              intruders: np.ndarray) -> tuple[str, str]:  # fmt: skip
    """coverage.csv and truth.csv rows of one sample as csv.writer writes them."""
    cov, truth = io.StringIO(), io.StringIO()
    ts = f"{t_s:.3f}"
    csv.writer(cov, lineterminator="\n").writerow((ts, f"{E:.9g}", f"{E_rep:.9g}", n))
    w = csv.writer(truth, lineterminator="\n")
    for kind, xy in (("robot", robots), ("intruder", intruders)):
        for i, (x, y) in enumerate(np.asarray(xy, dtype=float).reshape(-1, 2).tolist()):
            w.writerow((ts, kind, i + 1, f"{x:.6f}", f"{y:.6f}"))
    return cov.getvalue(), truth.getvalue()


@pytest.mark.parametrize("n_intruders", [0, 1, 4])
def test_sample_rows_are_what_csv_writer_writes(tmp_path: pathlib.Path, n_intruders: int) -> None:
    # Given a recording station, reports, and samples of 1..12 robots (some outside Q, large
    # and negative coordinates) with 0, 1 or 4 intruders
    gs = GroundStation(Mission(SQUARE), tmp_path)
    rng = np.random.default_rng(n_intruders)
    want_cov = [",".join(COVERAGE_COLUMNS) + "\n"]
    want_truth = [",".join(TRUTH_COLUMNS) + "\n"]
    for k in range(40):
        _reports(rng, gs._hs.cov)
        robots = rng.uniform(-3.0, 3.0, (int(rng.integers(1, 13)), 2)) * 10.0 ** rng.integers(-3, 4)
        intruders = rng.uniform(-6.0, 6.0, (n_intruders, 2))
        t_s = k * 0.1 + rng.uniform(0.0, 1e-4)
        # When the station samples them
        s = gs.sample(t_s, robots, intruders)
        cov_row, truth_rows = _csv_rows(t_s, s.E_true, s.E_reported, s.robots_reporting, robots,
                                        intruders)  # fmt: skip
        want_cov.append(cov_row)
        want_truth.append(truth_rows)
    gs.close()
    # Then both files hold what csv.writer writes, byte for byte
    assert (tmp_path / "coverage.csv").read_text() == "".join(want_cov)
    assert (tmp_path / "truth.csv").read_text() == "".join(want_truth)
