"""Reading back what a figure shows: its size, and where pixels of a given colour are.

The figures draw robots in tab:blue, intruders in tab:red and the series of a plot in
matplotlib's colour cycle (C0 tab:blue, C1 tab:orange, ...). Anti-aliasing blends edges,
so a pixel counts as a colour when it lies within ``tol`` of it in RGB; a marker or a
line of at least a pixel always has such pixels at its centre.
"""

from __future__ import annotations

import pathlib

import numpy as np
from matplotlib.colors import to_rgb
from matplotlib.image import imread

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def capture_figures(monkeypatch) -> list:
    """Every matplotlib Figure saved from now on (``Figure.savefig``), in order; the artists
    (lines, collections, titles) hold the data each figure drew."""
    from matplotlib.figure import Figure

    saved: list = []
    save = Figure.savefig

    def keep(fig, *args, **kwargs):
        saved.append(fig)
        return save(fig, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", keep)
    return saved


def markers(ax) -> dict[str, np.ndarray]:
    """The points an axes draws as "o" markers, by colour (e.g. robots and intruders)."""
    from matplotlib.colors import to_hex

    return {to_hex(ln.get_color()): ln.get_xydata() for ln in ax.get_lines() if ln.get_marker() == "o"}


def image(path: pathlib.Path, width: int | None = None, height: int | None = None) -> np.ndarray:
    """The PNG at ``path`` as (H, W, 3) floats; checks the signature and, if given, the size."""
    assert pathlib.Path(path).read_bytes()[:8] == PNG_MAGIC, path
    img = imread(path)[..., :3]
    if width is not None:
        assert img.shape[:2] == (height, width), (img.shape, (height, width))
    return img


def mask(img: np.ndarray, colour: str, tol: float = 0.06) -> np.ndarray:
    """Pixels of ``img`` within ``tol`` of ``colour`` (a matplotlib colour spec)."""
    return np.abs(img - np.array(to_rgb(colour))).max(axis=-1) <= tol


def panels(img: np.ndarray, rows: int, cols: int, top_px: int = 0) -> list[np.ndarray]:
    """The ``rows`` x ``cols`` grid of equal panels below a ``top_px`` title band, row by row."""
    body = img[top_px:]
    h, w = body.shape[0] // rows, body.shape[1] // cols
    return [body[r * h : (r + 1) * h, c * w : (c + 1) * w] for r in range(rows) for c in range(cols)]


def column_runs(m: np.ndarray) -> list[tuple[int, int, int]]:
    """Runs of adjacent columns that hold ``m`` pixels: (first column, last column, height in px)."""
    cols = m.any(axis=0)
    runs, start = [], None
    for x, on in enumerate([*cols, False]):
        if on and start is None:
            start = x
        elif not on and start is not None:
            runs.append((start, x - 1, int(m[:, start:x].any(axis=1).sum())))
            start = None
    return runs

