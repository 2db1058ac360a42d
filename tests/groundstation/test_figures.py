"""The figure functions draw the data they are given, also when the data hold NaN rows.

Each test reads the PNG back: its size, and the robots (blue), intruders (red), series
(the colour cycle) and bars found by colour in the panels where they belong.
"""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from groundstation.figures import (
    INTRUDER_COLOUR,
    ROBOT_COLOUR,
    _snapshot_index,
    plot_error,
    plot_link_stats,
    plot_snapshots,
)
from tests.figcheck import capture_figures, column_runs, image, mask, panels

SQUARE = np.array([(-2.5, -2.5), (2.5, -2.5), (2.5, 2.5), (-2.5, 2.5)])
TITLE_PX = 20  # the 0.4 in title band of the snapshot grid at 50 dpi


def _drawn(panel: np.ndarray) -> tuple[bool, bool]:
    """(robots drawn, intruders drawn) in one snapshot panel: marker-coloured pixels."""
    return bool(mask(panel, ROBOT_COLOUR).sum() >= 5), bool(mask(panel, INTRUDER_COLOUR).sum() >= 5)


@pytest.fixture
def figs(monkeypatch) -> list:
    return capture_figures(monkeypatch)


def _trajectories(n_t: int = 301, n_rob: int = 5, n_int: int = 2):
    t = np.linspace(0.0, 3.0, n_t)
    rng = np.random.default_rng(3)
    start = rng.uniform(-2.0, 2.0, size=(n_rob, 2))
    rob = start[None] * np.exp(-t)[:, None, None]
    ang = t[:, None] * np.array([1.0, -0.7])[:n_int]
    intr = np.stack([np.cos(ang), np.sin(ang)], axis=-1) * 0.5
    return t, rob, intr


def test_snapshots_png(tmp_path: pathlib.Path, figs: list) -> None:
    t, rob, intr = _trajectories()
    out = plot_snapshots(tmp_path / "snap.png", SQUARE, t, rob, intr, [0.0, 1.0, 2.0, 3.0],
                         "5R2I", dpi=50)
    # Then: 3 columns × 2 rows of 3.3 in panels (+0.4 in for the title) at 50 dpi, robots and
    # intruders in each of the four snapshot panels, nothing in the two spare ones
    img = image(out, width=round(3 * 3.3 * 50), height=round((2 * 3.3 + 0.4) * 50))
    assert [_drawn(p) for p in panels(img, 2, 3, TITLE_PX)] == [(True, True)] * 4 + [(False, False)] * 2
    # And each panel's markers are the robots and intruders at its snapshot time
    for ax, when in zip(figs[-1].axes, [0.0, 1.0, 2.0, 3.0]):
        i = _snapshot_index(t, rob, when)
        dots = [ln for ln in ax.get_lines() if ln.get_marker() == "o"]
        assert [ln.get_color() for ln in dots] == [ROBOT_COLOUR, INTRUDER_COLOUR]
        assert np.array_equal(dots[0].get_xydata(), rob[i]) and np.array_equal(dots[1].get_xydata(), intr[i])
        assert ax.get_title() == f"t = {t[i]:.2f} s"


def test_snapshots_skip_nan_rows(tmp_path: pathlib.Path) -> None:
    t, rob, intr = _trajectories()
    rob[100] = np.nan           # a whole row missing exactly at the snapshot time t = 1.0
    rob[150:160, 2] = np.nan    # one robot silent for a while
    intr[200, 1] = np.nan
    assert _snapshot_index(t, rob, 1.0) == 99
    assert _snapshot_index(t, rob, 1.55) == 149
    assert _snapshot_index(t, rob, -1.0) is None
    out = plot_snapshots(tmp_path / "snap_nan.png", SQUARE, t, rob, intr, [-1.0, 1.0, 2.0],
                         "with gaps", dpi=50)
    # Then the panel before any data is empty, the other two show robots and intruders
    img = image(out, width=round(3 * 3.3 * 50), height=round((3.3 + 0.4) * 50))
    assert [_drawn(p) for p in panels(img, 1, 3, TITLE_PX)] == [(False, False), (True, True), (True, True)]


def test_snapshots_without_intruders(tmp_path: pathlib.Path) -> None:
    t, rob, _ = _trajectories()
    out = plot_snapshots(tmp_path / "snap0.png", SQUARE, t, rob, np.zeros((len(t), 0, 2)),
                         [3.0], "5R0I", dpi=50)
    img = image(out, width=round(3.3 * 50), height=round(3.7 * 50))
    assert _drawn(img[TITLE_PX:]) == (True, False)


def test_error_png_with_nan_and_bound(tmp_path: pathlib.Path, figs: list) -> None:
    t = np.linspace(0.0, 3.0, 301)
    e1 = 8.0 * np.exp(-20.0 * t) + 1e-4
    e2 = 8.0 * np.exp(-5.0 * t) + 1e-3
    e1[50] = np.nan
    e2[10] = 0.0                # not drawable on a log axis: skipped
    out = plot_error(tmp_path / "err.png", {"rafc": (t, e1), "scat": (t, e2)}, k=20.0,
                     E0=None, title="9R3I", dpi=60)
    # Then the PNG has its size, and the axes hold both series without the NaN and the zero
    # sample, each in its own colour, and the dashed bound E0 e^(-20 t) from t = 0 (no E0
    # given: the larger first sample) down to a tenth of the smallest sample
    image(out, width=round(6.4 * 60), height=round(4.0 * 60))
    ax = figs[-1].axes[0]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert set(lines) == {"rafc", "scat", "8·exp(−20 t)"}
    keep1, keep2 = np.isfinite(e1), e2 > 0
    assert np.array_equal(lines["rafc"].get_xydata(), np.c_[t[keep1], e1[keep1]])
    assert np.array_equal(lines["scat"].get_xydata(), np.c_[t[keep2], e2[keep2]])
    assert lines["rafc"].get_color() != lines["scat"].get_color()
    bound = lines["8·exp(−20 t)"]
    tb, eb = bound.get_xdata(), bound.get_ydata()
    shown = np.isfinite(eb)
    assert bound.get_linestyle() == "--" and tb[0] == 0.0
    assert eb[shown] == pytest.approx(max(e1[0], e2[0]) * np.exp(-20.0 * tb[shown]), rel=1e-12)
    assert eb[shown].min() >= 1e-5 and ax.get_ylim()[0] == pytest.approx(1e-5)
    assert ax.get_yscale() == "log"
    # And without k there is one series and no bound
    out = plot_error(tmp_path / "err_nok.png", {"rafc": (t, e1)}, k=None, E0=None,
                     title="no bound", dpi=60)
    image(out, width=round(6.4 * 60), height=round(4.0 * 60))
    assert [ln.get_label() for ln in figs[-1].axes[0].get_lines()] == ["rafc"]


def test_link_stats_png(tmp_path: pathlib.Path) -> None:
    stats = {1: (990, 10), 2: (500, 0), 3: (0, 0), 4: (float("nan"), 3), 10: (800, 200)}
    out = plot_link_stats(tmp_path / "links.png", stats, dpi=60)
    width = round(max(4.0, 0.5 * 4 + 2.0) * 60)   # the NaN sender is skipped: 4 bars
    img = image(out, width=width, height=round(3.6 * 60))
    # Then two bars have height: sender 1 (1 % lost) and, rightmost and 20 times as tall,
    # sender 10 (20 %); senders 2 and 3 lost nothing
    bars = column_runs(mask(img, ROBOT_COLOUR))
    assert len(bars) == 2
    (x1, _, h1), (x10, _, h10) = bars
    assert x10 > x1 and 15 < h10 / h1 < 27
