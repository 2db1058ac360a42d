"""The compiled-kernel cache key covers everything baked into the machine code."""

from __future__ import annotations

import os
import pathlib
import shutil

import numba
import pytest

import firmware

ROOT = pathlib.Path(firmware.__file__).resolve().parent.parent


def _tree(tmp_path: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    fw = tmp_path / "firmware"
    pr = tmp_path / "protocol"
    shutil.copytree(ROOT / "firmware", fw, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "protocol", pr, ignore=shutil.ignore_patterns("__pycache__"))
    for pkg in firmware.CALLER_PACKAGES:
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return fw, pr


def test_regenerated_dialect_changes_the_key(tmp_path: pathlib.Path) -> None:
    # Given a copy of the firmware and protocol sources
    fw, pr = _tree(tmp_path)
    before = firmware.cache_key(fw, pr)
    assert before == firmware.cache_key(ROOT / "firmware", ROOT / "protocol")
    # When the generated dialect changes (the comms task freezes its field offsets)
    dialect = pr / "mavlink_swarmcov.py"
    dialect.write_text(dialect.read_text() + "\n# regenerated\n")
    # Then the kernels are cached under another key
    assert firmware.cache_key(fw, pr) != before


def test_firmware_sources_change_the_key_and_unrelated_protocol_files_do_not(
    tmp_path: pathlib.Path,
) -> None:
    # Given a copy of the sources
    fw, pr = _tree(tmp_path)
    before = firmware.cache_key(fw, pr)
    # When a protocol module the firmware never imports changes
    (pr / "netem.py").write_text((pr / "netem.py").read_text() + "\n# edited\n")
    # Then the key stays (the kernels do not depend on it)
    assert firmware.cache_key(fw, pr) == before
    # When a law changes
    (fw / "lloyd.py").write_text((fw / "lloyd.py").read_text() + "\n# edited\n")
    # Then the key changes
    assert firmware.cache_key(fw, pr) != before


def test_key_follows_protocol_imports_transitively(tmp_path: pathlib.Path) -> None:
    # Given a firmware module that imports a new protocol module, which imports another
    fw, pr = _tree(tmp_path)
    (pr / "hotcodec.py").write_text("from .hotcrc import TABLE\n")
    (pr / "hotcrc.py").write_text("TABLE = 1\n")
    (fw / "encoder.py").write_text("from protocol.hotcodec import TABLE\n")
    inputs = {f"{p.parent.name}/{p.name}" for p in firmware.compiled_inputs(fw, pr)}
    # Then both are compiled-in inputs, and editing the indirect one changes the key
    assert {"protocol/hotcodec.py", "protocol/hotcrc.py", "protocol/mavlink_swarmcov.py"} <= inputs
    before = firmware.cache_key(fw, pr)
    (pr / "hotcrc.py").write_text("TABLE = 2\n")
    assert firmware.cache_key(fw, pr) != before


def test_numba_uses_the_key() -> None:
    # Given the package as imported without NUMBA_CACHE_DIR (with it, the user chose the place)
    if os.environ.get("NUMBA_CACHE_DIR"):
        pytest.skip("NUMBA_CACHE_DIR is set")
    # Then numba's cache directory is named after the key of the real sources
    assert pathlib.Path(numba.config.CACHE_DIR).name == f"numba-{firmware.cache_key()}"


def test_kernels_beside_the_firmware_that_call_its_kernels_change_the_key(tmp_path: pathlib.Path) -> None:
    # Given a copy of the sources, the ground station's and the simulator's among them
    fw, pr = _tree(tmp_path)
    before = firmware.cache_key(fw, pr)
    inputs = {p.relative_to(tmp_path).as_posix() for p in firmware.compiled_inputs(fw, pr)}
    # Then the files with kernels that compile the firmware's in are inputs, the others not
    assert {"sitl/sim/fused.py", "sitl/sim/network.py", "groundstation/hear.py"} <= inputs
    assert "sitl/app/cli.py" not in inputs
    # When a file without kernels changes or comes, the key stays
    cli = tmp_path / "sitl" / "app" / "cli.py"
    cli.write_text(cli.read_text() + "\n# edited\n")
    (tmp_path / "groundstation" / "plain.py").write_text("X = 1\n")
    assert firmware.cache_key(fw, pr) == before
    # When one with a kernel comes, or the one-call tick changes, it does not
    (tmp_path / "groundstation" / "kern.py").write_text("from numba import njit\n")
    after_new = firmware.cache_key(fw, pr)
    assert after_new != before
    one = tmp_path / "sitl" / "sim" / "fused.py"
    one.write_text(one.read_text() + "\n# edited\n")
    assert firmware.cache_key(fw, pr) not in (before, after_new)
