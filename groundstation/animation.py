"""A run as an animation for slides: the paper's snapshot panel over time, E(t) alongside.

Each frame draws the snapshot panel of :func:`groundstation.figures.draw_snapshot` (Q,
Voronoi cells, robots blue, intruders red, trails) at one sample, next to
:func:`groundstation.figures.draw_error` (E_true and E_reported on a log axis with the
bound E(0)·e^(−kt)) with a marker at the frame's time. Frames: one per sample, at most
:data:`MAX_FRAMES` (longer runs take every n-th sample), shown at :data:`FPS` frames per
second, so a 10 Hz run of up to 15 s plays in real time and any run lasts at most 15 s
on a slide. Size: 960 × 400 px.

The GIF is written with Pillow (a matplotlib dependency), every frame with its own
64-colour palette; an MP4 (H.264, yuv420p) is written too when ``ffmpeg`` is on the PATH.
"""

from __future__ import annotations

import math
import pathlib
import shutil
import subprocess
from collections.abc import Mapping

import numpy as np
from PIL import Image

from .figures import ROBOT_COLOUR, _new_figure, draw_error, draw_snapshot

FPS = 10
MAX_FRAMES = 150
WIDTH_IN, HEIGHT_IN, DPI = 9.6, 4.0, 100  # 960 x 400 px
GIF_COLOURS = 64


def frame_indices(n_samples: int, max_frames: int = MAX_FRAMES) -> list[int]:
    """The samples drawn: all of them, or every n-th (and the last) when there are more than
    ``max_frames``."""
    if n_samples <= 0:
        return []
    stride = max(1, math.ceil(n_samples / max_frames))
    idx = list(range(0, n_samples, stride))
    if idx[-1] != n_samples - 1:
        if len(idx) == max_frames:
            idx[-1] = n_samples - 1
        else:
            idx.append(n_samples - 1)
    return idx


def _mp4_encoder(path: pathlib.Path, w: int, h: int, fps: int) -> subprocess.Popen | None:
    """An ffmpeg process that encodes raw RGB frames of ``w`` x ``h`` on its stdin into
    ``path`` (H.264), or None when ffmpeg is not on the PATH."""
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        return None
    return subprocess.Popen(
        [ffmpeg, "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24",
         "-s", f"{w}x{h}", "-r", str(fps), "-i", "-", "-an", "-vcodec", "libx264",
         "-pix_fmt", "yuv420p", str(path)],
        stdin=subprocess.PIPE, stderr=subprocess.DEVNULL)  # fmt: skip


def animate_run(
    path: str | pathlib.Path,
    domain: np.ndarray,
    times: np.ndarray,
    robot_xy: np.ndarray,
    intruder_xy: np.ndarray,
    E: Mapping[str, np.ndarray],
    k: float | None,
    E0: float | None,
    title: str,
    fps: int = FPS,
    max_frames: int = MAX_FRAMES,
    mp4: bool = True,
) -> list[pathlib.Path]:
    """Write ``path`` (GIF) and, with ``mp4`` and ffmpeg available, the same frames as
    ``path`` with suffix .mp4; return the files written.

    times (T,), robot_xy (T, N, 2), intruder_xy (T, m, 2), each ``E`` series (T,)."""
    gif = pathlib.Path(path)
    gif.parent.mkdir(parents=True, exist_ok=True)
    dom = np.asarray(domain, dtype=float)
    t = np.asarray(times, dtype=float)
    rob = np.asarray(robot_xy, dtype=float)
    intr = np.asarray(intruder_xy, dtype=float).reshape(len(t), -1, 2)
    series = {name: (t, np.asarray(v, dtype=float)) for name, v in E.items()}

    fig = _new_figure(WIDTH_IN, HEIGHT_IN, DPI)
    fig.suptitle(title, fontsize=11)
    ax_map = fig.add_axes((0.02, 0.08, 0.40, 0.80))
    ax_e = fig.add_axes((0.53, 0.14, 0.44, 0.72))
    draw_error(ax_e, series, k, E0)
    first = next(iter(series.values()))[1] if series else np.full(len(t), math.nan)
    (cursor,) = ax_e.plot([], [], "o", color=ROBOT_COLOUR, ms=6, zorder=5, animated=True)
    vline = ax_e.axvline(t[0] if len(t) else 0.0, color="0.3", lw=0.8, animated=True)
    # What stays: Q's frame, the ticks, the E(t) axes, drawn once. Each frame restores that
    # background and draws only what draw_snapshot adds, its title, and the E(t) cursor.
    draw_snapshot(ax_map, dom, t, rob, intr, -math.inf)
    ax_map.title.set_animated(True)
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    w, h = canvas.get_width_height()

    mp4_path = gif.with_suffix(".mp4")
    enc = _mp4_encoder(mp4_path, w, h, fps) if mp4 else None
    frames: list[Image.Image] = []
    try:
        for i in frame_indices(len(t), max_frames):
            canvas.restore_region(background)
            before = set(ax_map.get_children())
            draw_snapshot(ax_map, dom, t, rob, intr, float(t[i]))
            added = [a for a in ax_map.get_children() if a not in before]
            e_i = first[i]
            cursor.set_data([t[i]], [e_i] if math.isfinite(e_i) and e_i > 0 else [math.nan])
            vline.set_xdata([t[i], t[i]])
            for a in (*added, ax_map.title):
                ax_map.draw_artist(a)
            ax_e.draw_artist(vline)
            ax_e.draw_artist(cursor)
            for a in added:
                a.remove()
            rgb = np.asarray(canvas.buffer_rgba())[:, :, :3]
            if enc is not None:
                enc.stdin.write(rgb.tobytes())
            img = Image.fromarray(rgb)
            frames.append(img.quantize(colors=GIF_COLOURS, method=Image.Quantize.FASTOCTREE))
    finally:
        if enc is not None:
            enc.stdin.close()
            rc = enc.wait()
            if rc != 0:
                mp4_path.unlink(missing_ok=True)
                enc = None
    if not frames:
        raise ValueError("no samples to animate")
    frames[0].save(gif, save_all=True, append_images=frames[1:], duration=round(1000 / fps), loop=0)
    return [gif] + ([mp4_path] if enc is not None else [])
