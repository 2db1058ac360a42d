"""docs/parameters.md holds the table `python -m firmware.params` generates from PARAMS."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from firmware import params

DOC = Path(__file__).resolve().parents[2] / "docs" / "parameters.md"


def test_parameters_doc_is_the_generated_table() -> None:
    # Given docs/parameters.md as committed
    text = DOC.read_text(encoding="utf-8")
    # When its table block is regenerated from firmware/params.py
    # Then nothing changes (run `python -m firmware.params --into docs/parameters.md`)
    assert params.with_table(text) == text


def test_table_has_one_row_per_parameter_with_its_range() -> None:
    # Given the generated table
    rows = [r for r in params.markdown_table().splitlines() if r.startswith("| `")]
    # Then every parameter has a row, in table order, with its unit and limits
    assert [r.split("`")[1] for r in rows] == [p.name for p in params.PARAMS]
    vmax = next(r for r in rows if r.startswith("| `CTL_VMAX`"))
    assert vmax.split(" | ")[1:6] == ["REAL32", "2", "0.01", "20", "m/s"]


def test_a_changed_default_makes_the_doc_stale(monkeypatch: pytest.MonkeyPatch) -> None:
    # Given a parameter whose default is edited in firmware/params.py
    text = DOC.read_text(encoding="utf-8")
    p0 = params.PARAMS[0]
    monkeypatch.setattr(params, "PARAMS", (dataclasses.replace(p0, default=1),) + params.PARAMS[1:])
    # Then the committed doc no longer matches what the command generates
    assert params.with_table(text) != text


def test_bad_arguments_exit_2_with_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    # Given an unknown option or a file without the markers
    assert params.main(["--bogus"]) == 2
    assert params.main(["--into", str(DOC.with_name("no-such-file.md"))]) == 2
    # Then each prints one line on stderr
    assert len(capsys.readouterr().err.strip().splitlines()) == 2
