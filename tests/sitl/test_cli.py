"""The command line: bad input is one line on stderr and exit status 2, never a traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest

from sitl.app.cli import main

GOOD = """
name = "tiny"
robots = [[-1.0, 0.0], [1.0, 0.0]]
[domain]
vertices = [[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]]
"""


def _bad(capsys, argv) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("swarmcov: error:"), err
    assert "Traceback" not in err
    return lines[0]


def _file(tmp_path, text: str) -> str:
    p = tmp_path / "scenario.toml"
    p.write_text(text)
    return str(p)


def test_unknown_scenario(capsys):
    assert "unknown scenario 'nosuch'" in _bad(capsys, ["run", "nosuch"])


def test_missing_file(capsys, tmp_path):
    assert "no such file" in _bad(capsys, ["run", str(tmp_path / "x.toml")])


@pytest.mark.parametrize(
    "text, where",
    [
        ("name = 'x'\nrobots = [[0, 0]\n", "malformed TOML"),
        ('name = "x"\nrobots = [[0.0, 0.0]]\n', "missing required key 'domain'"),
        (GOOD.replace('name = "tiny"\n', ""), "missing required key 'name'"),
        (GOOD + "bogus = 1\n", "unknown key 'bogus'"),
        (GOOD.replace("[[-1.0, 0.0], [1.0, 0.0]]", "[[nan, 0.0]]"), "robots[0]"),
        (GOOD.replace("[-2.0, 2.0]]", "[0.0, 0.0], [-2.0, 2.0]]"), "convex"),
        (GOOD.replace("[[-1.0, 0.0], [1.0, 0.0]]", '"two"'), "robots"),
        (GOOD + "[[intruders]]\nmodel = 'teleport'\nstart = [0.0, 0.0]\n", "intruders[0].model"),
        (GOOD + "[[intruders]]\nmodel = 'circle'\nstart = [0.0, 0.0]\n", "missing required key 'center'"),
        (GOOD + "[firmware]\nCTL_VMAX = 1000.0\n", "CTL_VMAX"),
        (GOOD + "[firmware]\nNO_SUCH = 1.0\n", "unknown parameter 'NO_SUCH'"),
        (GOOD + "[vehicle]\nvmax_mps = -1.0\n", "vehicle.vmax_mps"),
    ],
)
def test_bad_scenario_files(capsys, tmp_path, text, where):
    assert where in _bad(capsys, ["run", _file(tmp_path, text), "--out", str(tmp_path / "o")])


@pytest.mark.parametrize(
    "extra, where",
    [
        (["--param", "CTL_VMAX=99999"], "CTL_VMAX"),
        (["--param", "CTL_VMAX"], "NAME=VALUE"),
        (["--controller", "pid"], "unknown controller 'pid'"),
        (["--duration", "nan"], "finite"),
        (["--duration", "-3"], "duration"),
        (["--noise", "-0.1"], "noise"),
        (["--seed", "abc"], "invalid int"),
    ],
)
def test_bad_parameters(capsys, tmp_path, extra, where):
    argv = ["run", _file(tmp_path, GOOD), "--out", str(tmp_path / "o"), *extra]
    assert where in _bad(capsys, argv)


def test_a_good_file_runs(capsys, tmp_path):
    assert main(["run", _file(tmp_path, GOOD), "--duration", "0.5", "--out", str(tmp_path / "o"),
                 "--no-figures"]) == 0  # fmt: skip
    assert "tiny lloyd" in capsys.readouterr().out
    assert (tmp_path / "o" / "summary.json").exists()


def test_the_installed_command_reports_without_traceback(tmp_path):
    p = subprocess.run([sys.executable, "-m", "sitl.app.cli", "run", "nosuch"], capture_output=True,
                       text=True, timeout=120)  # fmt: skip
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "Traceback" not in p.stderr
