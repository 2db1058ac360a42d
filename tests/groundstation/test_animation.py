"""figures/run.gif: the snapshot panel over time with E(t), read back with Pillow."""

from __future__ import annotations

import itertools
import shutil

import numpy as np
import pytest
from PIL import Image, ImageChops

from groundstation import animation
from groundstation.animation import animate_run, frame_indices
from sitl.app.cli import main
from sitl.sim.lockstep import Simulation
from sitl.sim.world import RunOptions
from sitl.sim.scenario import load


@pytest.fixture(scope="module")
def run_2s():
    sc = load("9r3i")
    return sc, Simulation(sc, RunOptions(duration_s=2.0)).run()


def _frames(path) -> list[Image.Image]:
    im = Image.open(path)
    out = []
    for k in range(im.n_frames):
        im.seek(k)
        out.append(im.convert("RGB"))
    return out


def test_frame_indices_keep_first_and_last_and_stay_within_the_cap():
    for n in range(1, 700):
        idx = frame_indices(n, 150)
        assert idx[0] == 0 and idx[-1] == n - 1
        assert len(idx) == min(n, 150) or (n > 150 and len(idx) <= 150)
        assert all(b > a for a, b in itertools.pairwise(idx))
    assert frame_indices(0) == []


def test_gif_has_one_frame_per_sample_at_the_stated_size_and_rate(run_2s, tmp_path, monkeypatch):
    sc, res = run_2s
    monkeypatch.setattr(animation.shutil, "which", lambda name: None)  # no ffmpeg: GIF only
    # When a 2 s run (21 samples at 10 Hz) is animated
    paths = animate_run(tmp_path / "run.gif", sc.domain, res.t_s, res.robot_xy, res.intruder_xy,
                        {"E_true": res.E_true, "E_reported": res.E_reported}, 20.0, res.E0, "9R3I")  # fmt: skip
    # Then there is a GIF only, 21 frames of 960 x 400 px, 100 ms each, looping
    assert paths == [tmp_path / "run.gif"] and not (tmp_path / "run.mp4").exists()
    im = Image.open(paths[0])
    assert im.format == "GIF" and im.size == (960, 400) and im.n_frames == len(res.t_s) == 21
    assert im.info["duration"] == 1000 // animation.FPS and im.info["loop"] == 0
    frames = _frames(paths[0])
    # and the picture moves: every frame differs from the one before, the last from the first
    for a, b in itertools.pairwise(frames):
        assert ImageChops.difference(a, b).getbbox() is not None
    # robots are drawn in blue on the map (left) half
    arr = np.asarray(frames[-1]).astype(int)
    blue = (abs(arr[:, :, 0] - 31) < 40) & (abs(arr[:, :, 1] - 119) < 40) & (abs(arr[:, :, 2] - 180) < 40)
    assert blue[:, :430].sum() > 200


def test_a_long_run_is_capped_at_the_frame_limit(run_2s, tmp_path, monkeypatch):
    sc, res = run_2s
    monkeypatch.setattr(animation.shutil, "which", lambda name: None)
    animate_run(tmp_path / "run.gif", sc.domain, res.t_s, res.robot_xy, res.intruder_xy,
                {"E_true": res.E_true}, None, None, "9R3I", max_frames=8)  # fmt: skip
    assert Image.open(tmp_path / "run.gif").n_frames == len(frame_indices(21, 8)) <= 8


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg is not installed")
def test_with_ffmpeg_an_mp4_is_written_too(run_2s, tmp_path):
    sc, res = run_2s
    paths = animate_run(tmp_path / "run.gif", sc.domain, res.t_s, res.robot_xy, res.intruder_xy,
                        {"E_true": res.E_true}, 20.0, res.E0, "9R3I")  # fmt: skip
    mp4 = tmp_path / "run.mp4"
    assert paths == [tmp_path / "run.gif", mp4]
    assert mp4.read_bytes()[4:8] == b"ftyp"


def test_swarmcov_run_animate_writes_figures_run_gif(tmp_path, monkeypatch):
    monkeypatch.setattr(animation.shutil, "which", lambda name: None)
    rc = main(["run", "5r1i", "--duration", "0.5", "--out", str(tmp_path), "--animate", "--no-mcap"])
    assert rc == 0
    im = Image.open(tmp_path / "figures" / "run.gif")
    assert im.n_frames == 6 and im.size == (960, 400)
