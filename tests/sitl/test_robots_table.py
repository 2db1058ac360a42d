"""``[robots]``: N robots from a count and a layout instead of N coordinates."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.app.cli import main
from sitl.sim.lockstep import Simulation
from sitl.sim.world import RunOptions
from sitl.sim.scenario import load, loads

Q = 'name = "gen"\n[domain]\nvertices = [[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]]\n'
TRI = 'name = "tri"\n[domain]\nvertices = [[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]]\n'


def _robots(text: str) -> np.ndarray:
    return loads(text, "gen.toml").robots


def test_random_layout_is_a_function_of_its_own_seed_and_keeps_the_margin():
    # Given a random layout of 120 robots, 1.5 m inside a triangle
    text = TRI + '[robots]\ncount = 120\nlayout = "random"\nseed = 4\nmargin_m = 1.5\n'
    a = _robots(text)
    # Then the same table gives the same robots, another seed other robots
    assert a.shape == (120, 2) and np.array_equal(a, _robots(text))
    assert not np.array_equal(a, _robots(text.replace("seed = 4", "seed = 5")))
    # and every robot is at least 1.5 m inside every edge (x >= 1.5, y >= 1.5, x + y <= 10 - 1.5√2)
    assert a.min() >= 1.5 and np.all(a.sum(axis=1) <= 10.0 - 1.5 * np.sqrt(2.0) + 1e-12)
    # and the run seed does not move them
    sc = loads(text + "seed = 99\n".replace("seed", "#"), "gen.toml")
    assert np.array_equal(sc.robots, a)


def test_random_layout_fills_the_area_uniformly():
    # Given 250 robots at random in the 20 m square
    a = _robots(Q + '[robots]\ncount = 250\nseed = 2\nmargin_m = 0\n')
    # Then each quadrant holds about a quarter (binomial sd ~ 6.8 robots)
    q = np.histogram2d(a[:, 0], a[:, 1], bins=2, range=[[-10, 10], [-10, 10]])[0]
    assert np.all(np.abs(q - 62.5) < 25), q


def test_grid_layout_is_row_by_row_on_cell_centres_of_the_area():
    # Given 6 robots on a grid in a 6 m x 4 m area
    a = _robots(Q + '[robots]\ncount = 6\nlayout = "grid"\narea = [[0.0, 0.0], [6.0, 4.0]]\nmargin_m = 0\n')
    # Then they sit on 3 columns x 2 rows, from the south-west, 2 m apart
    assert a.tolist() == [[1.0, 1.0], [3.0, 1.0], [5.0, 1.0], [1.0, 3.0], [3.0, 3.0], [5.0, 3.0]]


def test_grid_layout_drops_cells_outside_the_domain():
    # Given a grid over the triangle's bounding box
    a = _robots(TRI + '[robots]\ncount = 10\nlayout = "grid"\nmargin_m = 0.5\n')
    # Then all 10 robots are inside the triangle, 0.5 m from its edges, none coincident
    assert len(a) == 10 and a.min() >= 0.5
    assert np.all(a.sum(axis=1) <= 10.0 - 0.5 * np.sqrt(2.0))
    assert len({tuple(p) for p in a.tolist()}) == 10


@pytest.mark.parametrize(
    ("table", "where"),
    [
        ("count = 0", "robots.count: 0 is outside [1, 250]"),
        ("count = 251", "robots.count: 251 is outside [1, 250]"),
        ("count = 3.5", "robots.count: expected an integer"),
        ('layout = "grid"', "robots: missing required key 'count'"),
        ('count = 5\nlayout = "hex"', "robots.layout: 'hex' is not one of random, grid"),
        ("count = 5\ncolumns = 2", "robots: unknown key 'columns'"),
        ("count = 5\narea = [[1.0, 1.0], [0.0, 2.0]]", "robots.area: expected [[x_min, y_min]"),
        ("count = 5\nmargin_m = 20", "robots: the area holds no room"),
        ('count = 200\nlayout = "grid"\nmargin_m = 9.9', "robots: no grid of 200 robots fits"),
    ],
)
def test_malformed_robots_table_is_one_line_and_exit_2(capsys, tmp_path, table, where):
    # Given a scenario file with a bad [robots] table
    p = tmp_path / "gen.toml"
    p.write_text(Q + "[robots]\n" + table + "\n")
    # When it is run
    code = main(["run", str(p), "--out", str(tmp_path / "o")])
    # Then one line names the table and the problem, exit status 2
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("swarmcov: error:"), err
    assert where in err[0]


@pytest.mark.parametrize(("name", "n", "side"), [("100r2i", 100, 20.0), ("250r4i", 250, 32.0)])
def test_scale_scenarios_have_their_robots_inside_q_at_the_stated_density(name, n, side):
    sc = load(name)
    assert sc.robots.shape == (n, 2)
    assert np.all(np.abs(sc.robots) <= side / 2 - 0.5)
    assert 0.23 <= n / side**2 <= 0.26  # robots per m², as the files state
    assert sc.link_plan.config(1, 2, {}).range_m == 6.0


def test_a_hundred_robots_run_and_hear_only_robots_in_range():
    # Given 100R2I for a few ticks
    sim = Simulation(load("100r2i"), RunOptions(duration_s=0.3))
    res = sim.run()
    z0 = load("100r2i").robots
    # Then every robot heard someone, only robots within 6 m of it at the start (they
    # move at most 0.6 m in 0.3 s), and the ground station heard all hundred
    for i, node in enumerate(sim.nodes):
        heard = node.nbr_id[: node.n_nbr] - 1
        assert len(heard) > 0
        assert np.all(np.hypot(*(z0[heard] - z0[i]).T) <= 6.0 + 1.2)
    assert sum(1 for k in res.link if k != "all") == 100
