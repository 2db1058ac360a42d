"""Recording and bit-exact replay: a degraded-link lockstep run, replayed; tampering is caught."""

from __future__ import annotations

import struct
import subprocess
import sys

import pytest

from firmware import record
from sitl.app.cli import main
from sitl.sim.lockstep import Simulation
from sitl.sim.world import RunOptions
from sitl.sim.scenario import load


@pytest.fixture(scope="module")
def degraded_recording(tmp_path_factory):
    # Given 5R1I over lossy, late, jittery, duplicating links, with position noise, every robot recorded
    d = tmp_path_factory.mktemp("rec")
    opt = RunOptions(duration_s=1.5, record_dir=d, noise_m=0.01, detect_noise_m=0.02,
                     links={"loss": 0.2, "delay_ms": 30.0, "jitter_ms": 10.0, "duplicate": 0.05})  # fmt: skip
    res = Simulation(load("5r1i"), opt).run()
    assert res.link["all"]["lost"] > 0  # the links really were degraded
    return d


def test_a_degraded_run_replays_bit_for_bit(degraded_recording):
    for sysid in (1, 3):
        rec = record.load(degraded_recording / f"robot-{sysid}.swcrec")
        kinds = {k for k, _, _ in rec.events}
        assert {record.RADIO_IN, record.POSITION, record.DETECTIONS, record.RADIO_OUT, record.VEHICLE_OUT} <= kinds
        res = record.replay(rec)
        assert res.match, res.message
        assert res.ticks == 150 and res.outputs > 150


def _tampered(src, dst, kind: int, offset: int = 0) -> None:
    data = bytearray(src.read_bytes())
    rec = record.load(src)
    # locate the 40th record of ``kind`` and flip one bit of its payload
    i = len(record.MAGIC) + 4 + struct.unpack_from("<I", data, len(record.MAGIC))[0]
    seen = 0
    while True:
        k, _, length = struct.unpack_from("<BqI", data, i)
        i += 13
        if k == kind and length:
            seen += 1
            if seen == 40:
                data[i + min(offset, length - 1)] ^= 0x10
                break
        i += length
    assert rec.events  # the original loads
    dst.write_bytes(bytes(data))


@pytest.mark.parametrize("kind, offset", [(record.POSITION, 6), (record.RADIO_OUT, 12), (record.RADIO_IN, 14)])
def test_a_tampered_recording_is_reported_with_exit_1(degraded_recording, tmp_path, capsys, kind, offset):
    bad = tmp_path / "bad.swcrec"
    _tampered(degraded_recording / "robot-2.swcrec", bad, kind, offset)
    assert main(["replay", str(bad)]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mismatch:"), lines


def test_replay_cli_says_match(degraded_recording, capsys):
    assert main(["replay", str(degraded_recording / "robot-4.swcrec")]) == 0
    assert capsys.readouterr().out.startswith("match:")


def test_a_file_that_is_not_a_recording_is_bad_input(tmp_path):
    f = tmp_path / "x.swcrec"
    f.write_bytes(b"hello")
    p = subprocess.run([sys.executable, "-m", "sitl.app.cli", "replay", str(f)], check=False, capture_output=True,
                       text=True, timeout=60)  # fmt: skip
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "not a swarmcov recording" in p.stderr
