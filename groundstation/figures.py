"""Figures like the paper's Figs. 1–4, drawn from plain arrays.

Uses matplotlib's object API on the Agg canvas only (no pyplot, so no global figure state
and no screen), which keeps these safe to call from a recording process or a test. Rows
holding NaN (a robot not yet heard from, a dropped sample) are skipped, never drawn as 0.
"""

from __future__ import annotations

import math
import pathlib
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure

from groundstation.coverage import voronoi_cells

ROBOT_COLOUR = "tab:blue"
INTRUDER_COLOUR = "tab:red"
CELL_COLOUR = "0.45"


def _new_figure(width: float, height: float, dpi: int) -> Figure:
    fig = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | pathlib.Path) -> pathlib.Path:
    out = pathlib.Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png")
    return out


def _snapshot_index(times: np.ndarray, robot_xy: np.ndarray, when: float) -> int | None:
    """Last row at or before ``when`` whose robot positions are all finite (None: none)."""
    valid = np.isfinite(robot_xy).all(axis=(1, 2)) & np.isfinite(times) & (times <= when)
    rows = np.flatnonzero(valid)
    return int(rows[-1]) if len(rows) else None


def draw_snapshot(ax, domain: np.ndarray, t: np.ndarray, rob: np.ndarray, intr: np.ndarray,
                  when: float) -> int | None:  # fmt: skip
    """One snapshot panel on ``ax``: Q, the Voronoi cells, robots (blue) and intruders (red)
    with their trails, at the last complete row at or before ``when`` (returned; None: none).

    t (T,), rob (T, N, 2), intr (T, m, 2) as float arrays."""
    dom = domain
    lo, hi = dom.min(axis=0), dom.max(axis=0)
    pad = 0.05 * float((hi - lo).max())
    outline = np.vstack([dom, dom[:1]])
    ax.set_aspect("equal")
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.tick_params(labelsize=7)
    ax.plot(outline[:, 0], outline[:, 1], color="k", lw=1.0)
    idx = _snapshot_index(t, rob, when)
    if idx is None:
        ax.set_title(f"t = {when:.2f} s (no data)", fontsize=9)
        return None
    # Trails: NaN samples break the line instead of being drawn.
    ax.plot(rob[: idx + 1, :, 0], rob[: idx + 1, :, 1], color=ROBOT_COLOUR, lw=0.6, alpha=0.7)
    if intr.shape[1]:
        ax.plot(intr[: idx + 1, :, 0], intr[: idx + 1, :, 1], color=INTRUDER_COLOUR, lw=0.6,
                alpha=0.7)  # fmt: skip
    cells = [c for c in voronoi_cells(rob[idx], dom) if len(c)]
    ax.add_collection(PolyCollection(cells, facecolors="none", edgecolors=CELL_COLOUR,
                                     linewidths=0.8))  # fmt: skip
    ax.plot(rob[idx, :, 0], rob[idx, :, 1], "o", color=ROBOT_COLOUR, ms=5)
    here = intr[idx][np.isfinite(intr[idx]).all(axis=1)]
    ax.plot(here[:, 0], here[:, 1], "o", color=INTRUDER_COLOUR, ms=5)
    ax.set_title(f"t = {t[idx]:.2f} s", fontsize=9)
    return idx


def plot_snapshots(
    path: str | pathlib.Path,
    domain: np.ndarray,
    times: np.ndarray,
    robot_xy: np.ndarray,
    intruder_xy: np.ndarray,
    snapshot_times: Sequence[float],
    title: str,
    dpi: int = 100,
) -> pathlib.Path:
    """Grid of panels as in Figs. 1–3: Q, Voronoi cells, robots (blue), intruders (red) and
    their trails up to each snapshot time.

    times (T,), robot_xy (T, N, 2), intruder_xy (T, m, 2) with m ≥ 0. Each panel shows the
    last complete row at or before its snapshot time; its title gives that row's time.
    """
    dom = np.asarray(domain, dtype=float)
    t = np.asarray(times, dtype=float)
    rob = np.asarray(robot_xy, dtype=float)
    intr = np.asarray(intruder_xy, dtype=float).reshape(len(t), -1, 2)
    n = max(1, len(snapshot_times))
    ncols = min(n, 3)
    nrows = math.ceil(n / ncols)
    fig = _new_figure(3.3 * ncols, 3.3 * nrows + 0.4, dpi)
    fig.suptitle(title)
    for k in range(nrows * ncols):
        ax = fig.add_subplot(nrows, ncols, k + 1)
        if k >= len(snapshot_times):
            ax.set_axis_off()
            continue
        draw_snapshot(ax, dom, t, rob, intr, float(snapshot_times[k]))
    fig.tight_layout()
    return _save(fig, path)


def plot_error(
    path: str | pathlib.Path,
    series: Mapping[str, tuple[np.ndarray, np.ndarray]],
    k: float | None,
    E0: float | None,
    title: str,
    dpi: int = 100,
    marks: Sequence[tuple[float, float | None, str]] = (),
) -> pathlib.Path:
    """E(t) on a log axis (Fig. 4), with the bound E(0)·e^(−kt) of eq. (19) dashed.

    ``marks``: faults as (start s, end s or None, label): a dotted line at the start, a
    shaded span to the end when it has one, the label at the top.

    ``series`` maps a label to (t, E). Non-finite and non-positive samples are skipped
    (a log axis cannot show them). Without ``E0`` the bound starts at the largest first
    sample of the series. The bound is drawn only down to a tenth of the smallest sample,
    so an exponential falling for seconds does not squash the data into the top decade.
    """
    fig = _new_figure(6.4, 4.0, dpi)
    ax = fig.add_subplot(1, 1, 1)
    draw_error(ax, series, k, E0)
    for t0, t1, label in marks:
        ax.axvline(t0, color="0.3", ls=":", lw=1.0)
        if t1 is not None and t1 > t0:
            ax.axvspan(t0, t1, color="0.5", alpha=0.15, lw=0)
        ax.annotate(label, (t0, 1.0), xycoords=("data", "axes fraction"), xytext=(2, -10),
                    textcoords="offset points", fontsize=7, color="0.2")  # fmt: skip
    ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def draw_error(
    ax,
    series: Mapping[str, tuple[np.ndarray, np.ndarray]],
    k: float | None,
    E0: float | None,
) -> None:
    """The axes of :func:`plot_error` (everything but the title) on ``ax``."""
    t_min, t_max, e_min, e_first = math.inf, -math.inf, math.inf, -math.inf
    for label, (ts, es) in series.items():
        ts = np.asarray(ts, dtype=float)
        es = np.asarray(es, dtype=float)
        keep = np.isfinite(ts) & np.isfinite(es) & (es > 0.0)
        ts, es = ts[keep], es[keep]
        if len(ts) == 0:
            continue
        ax.semilogy(ts, es, lw=1.2, label=label)
        t_min, t_max = min(t_min, ts.min()), max(t_max, ts.max())
        e_min, e_first = min(e_min, es.min()), max(e_first, es[0])
    if k is not None and math.isfinite(t_min):
        e0 = float(E0) if E0 is not None else e_first
        floor = e_min / 10.0
        # Sample the bound where it is visible: from t_min until it meets the floor.
        t_end = t_max
        if k > 0.0 and e0 > floor:
            t_end = min(t_max, t_min + math.log(e0 / floor) / k)
        tb = np.linspace(t_min, t_end, 400)
        bound = e0 * np.exp(-k * (tb - t_min))  # eq. (19)
        bound[bound < floor] = np.nan
        ax.semilogy(tb, bound, "k--", lw=1.0, label=f"{e0:.3g}·exp(−{k:g} t)")
        ax.set_ylim(bottom=floor)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("coverage error E")
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)


def plot_link_stats(
    path: str | pathlib.Path,
    per_sender: Mapping[int, tuple[float, float]],
    title: str = "MAVLink loss per sender",
    dpi: int = 100,
) -> pathlib.Path:
    """Bar chart of the fraction of frames lost per sender (from MAVLink sequence numbers).

    ``per_sender`` maps a sender (a system id, or "sysid:compid" when a system has several
    components) to (received, lost) counts; each bar is labelled with
    lost/expected. Senders with non-finite counts are skipped.
    """
    def order(s):  # "3" < "3:1" < "3:191" < "4"
        parts = str(s).split(":")
        return tuple(int(p) for p in parts) if all(p.isdigit() for p in parts) else (1 << 30, str(s))

    rows = sorted(((str(s), float(r), float(lo)) for s, (r, lo) in per_sender.items()
                   if math.isfinite(float(r)) and math.isfinite(float(lo))), key=lambda row: order(row[0]))
    fig = _new_figure(max(4.0, 0.5 * len(rows) + 2.0), 3.6, dpi)
    ax = fig.add_subplot(1, 1, 1)
    if rows:
        ids = [str(s) for s, _, _ in rows]
        expected = np.array([r + lo for _, r, lo in rows])
        lost = np.array([lo for _, _, lo in rows])
        pct = np.divide(100.0 * lost, expected, out=np.zeros_like(lost), where=expected > 0)
        bars = ax.bar(ids, pct, color=ROBOT_COLOUR)
        for bar, lo, ex in zip(bars, lost, expected):
            ax.annotate(f"{lo:.0f}/{ex:.0f}", (bar.get_x() + bar.get_width() / 2,
                                               bar.get_height()),
                        ha="center", va="bottom", fontsize=7)
        ax.set_ylim(0.0, max(1.0, float(pct.max()) * 1.2))
    else:
        ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("sender system id")
    ax.set_ylabel("loss (%)")
    ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_flight_states(
    path: str | pathlib.Path,
    flight: Mapping[str, Mapping],
    duration_s: float,
    title: str = "flight states",
    dpi: int = 100,
) -> pathlib.Path:
    """One row per robot: its flight-manager state over time (from COVERAGE_STATE.flight_state).

    ``flight`` is the ground station's ``flight_summary()``: sysid -> {"transitions": [[t_s, state], ...]}.
    """
    robots = sorted(flight, key=int)
    names: list[str] = []
    for r in robots:
        for _, name in flight[r]["transitions"]:
            if name not in names:
                names.append(name)
    colours = {n: f"C{i % 10}" for i, n in enumerate(names)}
    fig = _new_figure(8.0, max(2.5, 0.35 * len(robots) + 1.5), dpi)
    ax = fig.add_subplot(1, 1, 1)
    for row, r in enumerate(robots):
        tr = flight[r]["transitions"]
        for k, (t0, name) in enumerate(tr):
            t1 = tr[k + 1][0] if k + 1 < len(tr) else duration_s
            ax.barh(row, max(t1 - t0, 0.0), left=t0, color=colours[name], edgecolor="none")
    ax.set_yticks(range(len(robots)), [f"robot {r}" for r in robots])
    ax.set_xlim(0.0, max(duration_s, 1e-3))
    ax.set_xlabel("time (s)")
    ax.set_title(title)
    handles = [matplotlib_patch(colours[n], n) for n in names]
    ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    return _save(fig, path)


def matplotlib_patch(colour: str, label: str):
    from matplotlib.patches import Patch

    return Patch(color=colour, label=label)
