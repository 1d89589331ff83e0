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
    ep = pd.DataFrame({"outcome": [2, 2, 3, 4, 5], "nav_time": [10.0, 12.0, 5.0, 50.0, 7.0],
                       "path_length": [1.0, 2.0, 3.0, 4.0, 2.5],
                       "itr": [0.0, 10.0, 0.0, 10.0, 5.0]})
    row = G.cell_row(ep)
    # the outcomes: goal, goal, a human, timeout, an obstacle
    assert (row["SR"], row["CR"], row["TR"], row["CR_obstacle"]) == (0.4, 0.2, 0.2, 0.2)
    assert row["num_cases"] == 5
    ep = ep.iloc[:4]
    row = G.cell_row(ep)
    assert row["SR"] == 0.5 and row["CR"] == 0.25 and row["CR_obstacle"] == 0.0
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
    # HH Attn runs on another crowd size than it was trained with (20)
    res = main(["pretrained:constvel-tgrf-orca", "--cases", "2", "--batch", "2",
                "--no-progress", "--grid", "env.num_humans=3,30", "--out", str(tmp_path / "n")])
    assert [c["env.num_humans"] for c in res["cells"]] == [3, 30]


def test_a_net_sized_for_its_crowd_refuses_other_crowds_before_any_cell_runs():
    from crowdrl.experiment import RunSpec, make_actor_critic
    from crowdrl.policy import LoadedPolicy

    spec = RunSpec(method="dsrnn", env_overrides={"num_humans": 4})
    pol = LoadedPolicy(spec, {"net_size": "small"}, model=make_actor_critic(spec, "small"))
    assert not pol.any_crowd_size

    def never(make_env):
        raise AssertionError("a cell ran")

    with pytest.raises(ValueError, match=r"grid cell \{'env.num_humans': 5\}.*\[4 humans"):
        G.evaluate_grid(pol, G.parse_grid(["env.num_humans=4,5"]), evaluate_cell=never)


def test_cell_row_has_the_human_costs_where_measured():
    ep = pd.DataFrame({"outcome": [2, 2], "nav_time": [10.0, 12.0], "path_length": [1.0, 2.0],
                       "itr": [0.0, 0.0], "human_delay": [0.5, 1.5],
                       "human_extra_path": [0.0, 0.2], "human_closest": [1.0, 3.0]})
    row = G.cell_row(ep)
    assert row["human_delay"] == 1.0 and row["human_closest"] == 2.0
    assert row["human_extra_path"] == pytest.approx(0.1)
    assert "human_delay" not in G.cell_row(ep.drop(columns=list(G.HUMAN_METRICS)))


def test_grid_layout_is_checked_from_the_spec_alone():
    from crowdrl.experiment import RunSpec

    spec = RunSpec(method="constvel", env_overrides={"num_humans": 5})
    G.check_grid_layout(spec, G.parse_grid(["humans=orca,sf", "scenario=parallel_traffic"]))
    with pytest.raises(ValueError, match="grid cell {'env.num_humans': 6}.*5 humans"):
        G.check_grid_layout(spec, G.parse_grid(["env.num_humans=5,6"]))
    G.check_grid_layout(spec, G.parse_grid(["env.num_humans=5,6"]), any_crowd_size=True)


def test_a_run_evaluates_its_eval_grid_before_it_is_complete(tmp_path):
    """``eval.grid``: after training, every cell on the run's test cases into grid.csv; the
    cell of the run's own setting is its eval.json; with the robot invisible the humans pay
    nothing; a bad grid is refused before any compute."""
    import json

    from test_run import FAST, _run

    _run(*FAST, 'eval.grid=["humans=orca,sf","env.robot_visible=false,true"]',
         f"results_dir={tmp_path}", "sweep=g", "report=false")
    d = tmp_path / "g" / "constvel-tgrf-orca-s0"
    table = pd.read_csv(d / "grid.csv")
    assert len(table) == 4 and (d / "grid_sr.png").exists()
    assert list(table.columns[:2]) == ["humans", "env.robot_visible"]
    ev = json.loads((d / "eval.json").read_text())
    own = table[(table["humans"] == "orca") & ~table["env.robot_visible"]].iloc[0]
    assert own["SR"] == ev["SR"] and own["num_cases"] == 6
    hidden = table[~table["env.robot_visible"]]
    assert (hidden["human_delay"] == 0).all() and (hidden["human_extra_path"] == 0).all()
    assert "grid_eval_wall_s" in json.loads((d / "COMPLETE").read_text())
    for bad, word in (('eval.grid=["speed=1"]', "eval.grid"),
                      ('eval.grid=["env.num_humans=6"]', "env.num_humans")):
        # DS-RNN: its spatial-edge states are sized for its crowd (HH Attn would run)
        out = _run(*FAST, "method=dsrnn", bad, f"results_dir={tmp_path}", "sweep=bad",
                   check=False)
        assert out.returncode != 0 and word in out.stderr
        assert not (tmp_path / "bad").exists()


def test_the_eval_grid_is_not_part_of_a_runs_identity():
    from crowdrl.experiment.spec import comparable, record_diff

    old = {"seed": 0, "eval": {"num_cases": 500}}  # written before eval.grid existed
    new = {"seed": 0, "eval": {"num_cases": 500, "grid": ["humans=orca,sf"]}}
    assert record_diff(comparable(old), comparable(new)) == []
