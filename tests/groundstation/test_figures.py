"""The figure functions write real PNGs, also when the data hold NaN rows."""

from __future__ import annotations

import pathlib

import numpy as np
from matplotlib.image import imread

from groundstation.figures import _snapshot_index, plot_error, plot_link_stats, plot_snapshots

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SQUARE = np.array([(-2.5, -2.5), (2.5, -2.5), (2.5, 2.5), (-2.5, 2.5)])


def _check_png(path: pathlib.Path, width: int, height: int) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    img = imread(path)
    assert img.shape[:2] == (height, width)
    # Not a blank canvas: something was drawn.
    assert float(img[..., :3].std()) > 0.01


def _trajectories(n_t: int = 301, n_rob: int = 5, n_int: int = 2):
    t = np.linspace(0.0, 3.0, n_t)
    rng = np.random.default_rng(3)
    start = rng.uniform(-2.0, 2.0, size=(n_rob, 2))
    rob = start[None] * np.exp(-t)[:, None, None]
    ang = t[:, None] * np.array([1.0, -0.7])[:n_int]
    intr = np.stack([np.cos(ang), np.sin(ang)], axis=-1) * 0.5
    return t, rob, intr


def test_snapshots_png(tmp_path: pathlib.Path) -> None:
    t, rob, intr = _trajectories()
    out = plot_snapshots(tmp_path / "snap.png", SQUARE, t, rob, intr, [0.0, 1.0, 2.0, 3.0],
                         "5R2I", dpi=50)
    # 3 columns × 2 rows of 3.3 in panels (+0.4 in for the title) at 50 dpi.
    _check_png(out, width=round(3 * 3.3 * 50), height=round((2 * 3.3 + 0.4) * 50))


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
    _check_png(out, width=round(3 * 3.3 * 50), height=round((3.3 + 0.4) * 50))


def test_snapshots_without_intruders(tmp_path: pathlib.Path) -> None:
    t, rob, _ = _trajectories()
    out = plot_snapshots(tmp_path / "snap0.png", SQUARE, t, rob, np.zeros((len(t), 0, 2)),
                         [3.0], "5R0I", dpi=50)
    _check_png(out, width=round(3.3 * 50), height=round(3.7 * 50))


def test_error_png_with_nan_and_bound(tmp_path: pathlib.Path) -> None:
    t = np.linspace(0.0, 3.0, 301)
    e1 = 8.0 * np.exp(-20.0 * t) + 1e-4
    e2 = 8.0 * np.exp(-5.0 * t) + 1e-3
    e1[50] = np.nan
    e2[10] = 0.0                # not drawable on a log axis: skipped
    out = plot_error(tmp_path / "err.png", {"rafc": (t, e1), "scat": (t, e2)}, k=20.0,
                     E0=None, title="9R3I", dpi=60)
    _check_png(out, width=round(6.4 * 60), height=round(4.0 * 60))
    out = plot_error(tmp_path / "err_nok.png", {"rafc": (t, e1)}, k=None, E0=None,
                     title="no bound", dpi=60)
    _check_png(out, width=round(6.4 * 60), height=round(4.0 * 60))


def test_link_stats_png(tmp_path: pathlib.Path) -> None:
    stats = {1: (990, 10), 2: (500, 0), 3: (0, 0), 4: (float("nan"), 3), 10: (800, 200)}
    out = plot_link_stats(tmp_path / "links.png", stats, dpi=60)
    width = round(max(4.0, 0.5 * 4 + 2.0) * 60)   # the NaN sender is skipped: 4 bars
    _check_png(out, width=width, height=round(3.6 * 60))
