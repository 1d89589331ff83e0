"""``python -m crowdrl.evaluate POLICY --grid ...``: one policy on every cell of a grid."""

import math

import pandas as pd
import pytest

from crowdrl import evaluate_grid as G
from crowdrl.evaluate_cli import main


def test_parse_grid_and_cells():
    grid = G.parse_grid(["scenario=circle_crossing,square_crossing", "humans=orca,sf",
                         "env.num_humans=10,20", "env.randomize_attributes=false"])
    assert grid["env.num_humans"] == [10, 20] and grid["env.randomize_attributes"] == [False]
    cells = G.grid_cells(grid)
    assert len(cells) == 8 and cells[1] == {"scenario": "circle_crossing", "humans": "orca",
                                             "env.num_humans": 20,
                                             "env.randomize_attributes": False}
    over = G.cell_overrides(cells[1], {"time_limit": 30.0})
    assert over == {"humans": "orca", "env_overrides": {
        "time_limit": 30.0, "scenario": "circle_crossing", "num_humans": 20,
        "randomize_attributes": False}}


@pytest.mark.parametrize("items, word", [(["speed=1,2"], "'speed'"),
                                         (["env.no_such_field=1"], "'env.no_such_field'"),
                                         (["humans"], "'humans'"),
                                         (["humans=orca", "humans=sf"], "'humans=sf'"),
                                         ([], "at least one")])
def test_parse_grid_errors_name_the_axis(items, word):
    with pytest.raises(ValueError, match=word):
        G.parse_grid(items)


def test_cell_row_with_cis_over_cases():
    ep = pd.DataFrame({"outcome": [2, 2, 3, 4], "nav_time": [10.0, 12.0, 5.0, 50.0],
                       "path_length": [1.0, 2.0, 3.0, 4.0], "itr": [0.0, 10.0, 0.0, 10.0]})
    row = G.cell_row(ep)
    assert row["SR"] == 0.5 and row["CR"] == 0.25 and row["num_cases"] == 4
    assert row["NT"] == 11.0 and row["PL"] == 2.5 and row["ITR"] == 5.0
    assert row["SR_lo"] < 0.5 < row["SR_hi"] and row["NT_lo"] < 11.0 < row["NT_hi"]
    one = G.cell_row(ep.iloc[:1])
    assert math.isnan(one["SR_lo"])  # no interval from one case


def test_grid_cli_smoke(tmp_path, capsys):
    """A shipped policy on a 2-cell grid, tiny: the table, its CIs and the heatmap."""
    out = tmp_path / "grid"
    res = main(["pretrained:constvel-tgrf-orca", "--cases", "2", "--batch", "2",
                "--no-progress", "--grid", "humans=orca,sf", "env.time_limit=4", "--out",
                str(out)])
    table = pd.read_csv(out / "grid.csv")
    assert table["humans"].tolist() == ["orca", "sf"] and (table["env.time_limit"] == 4).all()
    assert (table["num_cases"] == 2).all() and table["SR"].between(0, 1).all()
    for m in G.GRID_METRICS:
        assert {m, f"{m}_lo", f"{m}_hi"} <= set(table.columns)
    assert (table["PL"] > 0).all()
    assert (out / "grid_sr.png").stat().st_size > 0
    assert len(res["cells"]) == 2
    with pytest.raises(SystemExit):  # refuses to replace the table without --overwrite
        main(["pretrained:constvel-tgrf-orca", "--grid", "humans=orca", "--out", str(out)])
    with pytest.raises(SystemExit, match="env.num_humans"):  # caught before any cell runs
        main(["pretrained:constvel-tgrf-orca", "--cases", "1", "--no-progress", "--grid",
              "env.num_humans=3", "--out", str(tmp_path / "bad")])
