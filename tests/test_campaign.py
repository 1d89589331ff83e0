"""sweeps/campaign.py: the campaign's run list and the parts it hands out."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("campaign", ROOT / "sweeps" / "campaign.py")
campaign = importlib.util.module_from_spec(spec)
sys.modules["campaign"] = campaign  # dataclasses look their module up
spec.loader.exec_module(campaign)


def test_run_list_matches_the_grids():
    counts = {g: len(campaign.grid_runs(g)) for g in campaign.GRIDS}
    assert counts == {"table1": 30, "table2": 24, "fig8": 6, "table1_fork": 6,
                      "table2_sfgst": 6, "table1_fork_truth": 3, "seeds8": 30, "seeds8_sf": 10,
                      "tune_lr1e-3": 6, "tune_lr5e-4": 9, "tune_lr2e-3": 9, "budget8m": 9,
                      "claim3_paper": 6, "shipped": 1, "cross_eval": 12,
                      "obstacles": 2}
    runs = campaign.campaign()
    assert len({(r.dir, r.name) for r in runs}) == 75 + 40 + 24 + 15 + 1 + 12 + 2
    assert len(campaign.core(runs)) == 66
    assert [r.name for r in runs[:4]] == list(campaign.PRETRAINED)
    assert all("+sfgst" in r.name for r in runs if r.grid == "table2_sfgst")
    phase = [3 + campaign.BUDGET.index(r.grid) if r.grid in campaign.BUDGET
             else 2.5 if r.grid in campaign.CROSS_EVAL else 2 if r.grid in campaign.TUNING
             else 1 if r.grid in campaign.SEEDS8
             else 0.6 if r.grid in campaign.OBSTACLES else 0.5 if r.grid in campaign.SHIPPED
             else 0 if r.grid in campaign.EXTRA
             else -1 for r in runs]
    # the 66, the 9 extras, seeds 3-7, the tuning, the cross-evaluation, 8 M env-steps, the
    # paper's profile
    assert phase == sorted(phase)
    assert phase.count(0) == 9
    seeds8 = [r for r in runs if r.grid in campaign.SEEDS8]
    # seed by seed over all eight Tier-1 groups, which join Tables I and II's folders
    assert [r.name.rsplit("-s", 1)[1] for r in seeds8] == [str(s) for s in range(3, 8)
                                                           for _ in range(8)]
    assert {r.folder for r in seeds8} == {"table1", "table2"}
    tuned = [r for r in runs if r.grid in campaign.TUNING]
    assert {r.dir.parent.name for r in tuned} == {"lr5e-4_lin_e5", "lr1e-3_lin_e5",
                                                  "lr2e-3_lin_e5"}
    assert all(r.dir.parents[1] == campaign.RESULTS / "tuning" for r in tuned)
    assert "train.lr=0.0005" in next(r for r in tuned if r.folder == "lr5e-4_lin_e5").command()
    # the budget grids run their own preset, into their own results folders
    long = [r for r in runs if r.grid == "budget8m"]
    assert {r.train for r in long} == {"cpu8m"} and all("train=cpu8m" in r.command()
                                                         for r in long)
    assert long[0].dir.parents[1] == campaign.RESULTS / "paper_cpu8m"
    paper = [r for r in runs if r.grid == "claim3_paper"]
    assert {r.name for r in paper} == {f"truth-{w}-orca-s{s}" for w in ("liu", "tgrf")
                                       for s in range(3)}
    assert paper[0].dir.parents[1] == campaign.RESULTS / "paper_profile"
    assert "train=paper" in paper[0].command() and "train.checkpoint_series_every=417" in (
        paper[0].command())
    # the cross-evaluation: its own folder, 20 grid cells each evaluated before COMPLETE
    cross = [r for r in runs if r.grid == "cross_eval"]
    assert {r.name for r in cross} == {f"constvel-{w}-{h}-s{s}" for w in ("tgrf", "liu")
                                       for h in ("orca", "sf") for s in (20, 21, 22)}
    assert cross[0].dir.parents[1] == campaign.RESULTS / "cross_eval"
    assert campaign.grid_minutes(cross[0]) == pytest.approx(20 * campaign.GRID_CELL_MINUTES)
    assert campaign.grid_minutes(long[0]) == 0.0
    # another preset's campaign is the 66 + extras only
    assert len(campaign.campaign("cpu_v1")) == 75
    assert {r.name for r in runs if r.grid == "table1_fork_truth"} == {
        f"truth-liu_fork-orca-s{s}" for s in range(3)}


def _defaults(monkeypatch):
    """Fixed default estimates (the tests are about the logic, not today's rates)."""
    monkeypatch.setattr(campaign, "DEFAULT_MINUTES", {"dsrnn": 90.0, "gst": 55.0})
    monkeypatch.setattr(campaign, "OTHER_MINUTES", 42.0)


def test_next_part_fits_the_hours(monkeypatch, tmp_path):
    monkeypatch.setattr(campaign, "RESULTS", tmp_path)  # nothing done yet
    _defaults(monkeypatch)
    runs = campaign.campaign()
    lanes = campaign.next_part(runs, hours=2.5, jobs=2)
    est = campaign.minutes(runs)
    assert len(lanes) == 2
    for lane in lanes:
        assert sum(est[campaign.est_key(r)] for r in lane) <= 150
    assert lanes[0][0].name == "constvel-tgrf-orca-s0"
    assert "--config-name table1 method=constvel reward=tgrf humans=orca seed=0 train=cpu" in (
        lanes[0][0].command())
    assert lanes[0][0].command().endswith("train.threads=1 report=false")
    old = campaign.campaign("cpu_v1")[0]
    assert old.dir == tmp_path / "paper_cpu_v1" / "table1" / old.name
    assert "train=cpu_v1" in old.command()
    assert campaign.next_part(runs, hours=0.6, jobs=2) == []


def _fake_run(tmp_path, run, frames: int | None, complete: dict | None = None):
    d = run.dir
    d.mkdir(parents=True)
    (d / "config.yaml").write_text("train:\n  total_env_steps: 4000\n")
    if frames is not None:
        (d / "progress.csv").write_text(f"update,frames\n1,{frames}\n")
    if complete is not None:
        (d / "COMPLETE").write_text(__import__("json").dumps(complete))


def test_partial_runs_resume_first_with_their_remaining_time(monkeypatch, tmp_path):
    monkeypatch.setattr(campaign, "RESULTS", tmp_path)
    _defaults(monkeypatch)
    runs = campaign.campaign()
    by_name = {(r.grid, r.name): r for r in runs}
    # a finished const-vel ORCA run: 100 min of training + series (its wall_s is one sitting's)
    _fake_run(tmp_path, by_name["table1", "constvel-tgrf-orca-s0"], 4000,
              {"wall_s": 60.0, "train_wall_s": 5400.0, "series_eval_wall_s": 600.0})
    late = by_name["table1", "constvel-liu-orca-s2"]
    _fake_run(tmp_path, late, frames=3000)  # 3/4 trained
    assert campaign.minutes(runs)["constvel", "orca", "cpu"] == 100.0
    assert campaign.left_of(late) == 0.25
    lanes = campaign.next_part(runs, hours=0.6, jobs=2)
    assert lanes == [[late]]  # 25 min left fits 36 minutes; nothing else does (>= 42 min)


def test_estimate_is_the_latest_finished_run_and_roots_follow_the_grids(monkeypatch, tmp_path):
    """A method's estimate is its most recently finished run (faster code later counts, an old
    slow run does not pull it up); run folders live in the grid's results_dir."""
    monkeypatch.setattr(campaign, "RESULTS", tmp_path)
    runs = campaign.campaign()
    by_name = {(r.grid, r.name): r for r in runs}
    _fake_run(tmp_path, by_name["table1", "constvel-tgrf-orca-s0"], 4000,
              {"train_wall_s": 3000.0, "series_eval_wall_s": 0.0,
               "finished": "2026-12-16T10:00:00"})
    _fake_run(tmp_path, by_name["table1", "constvel-liu-orca-s0"], 4000,
              {"train_wall_s": 1200.0, "series_eval_wall_s": 0.0,
               "finished": "2026-12-17T10:00:00"})
    assert campaign.minutes(runs)["constvel", "orca", "cpu"] == 20.0
    assert campaign.results_root("table2", "cpu") == tmp_path / "paper_cpu"
    fig8 = next(r for r in runs if r.grid == "fig8")
    assert fig8.dir == tmp_path / "paper_cpu" / fig8.folder / fig8.name


def test_finished_lists_runs_git_lacks_with_their_table_rows(monkeypatch, tmp_path):
    import subprocess

    monkeypatch.setattr(campaign, "ROOT", tmp_path)
    monkeypatch.setattr(campaign, "RESULTS", tmp_path / "results")
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    runs = campaign.campaign()
    by_name = {(r.grid, r.name): r for r in runs}
    a, b = by_name["table1", "constvel-tgrf-orca-s0"], by_name["table2", "gst-liu-sf-s1"]
    for r in (a, b):
        _fake_run(tmp_path, r, 4000, {"train_wall_s": 720.0, "series_eval_wall_s": 90.0,
                                      "commit": "0123456789abcdef", "summary": {"SR": 0.9125}})
        (r.dir / "checkpoint_evals.csv").write_text(
            "update,frames,cases,SR,CR\n47,1,500,0.056,0.4\n95,2,500,0.5,0.2\n")
    subprocess.run(["git", "add", str(a.dir / "COMPLETE")], cwd=tmp_path, check=True)
    assert campaign.uncommitted(runs) == [b]
    assert campaign.table_row(b) == (
        "| `table2/gst-liu-sf-s1` | 0.912 | 6 50 | 12.0 min, 1.5 min | `0123456` |")
    parts = [{"from_update": 0, "commit": None}, {"from_update": 67, "commit": "6e0abce84283"}]
    assert campaign.code_cell({"commit": "6e0abce84283", "training_parts": parts}) == (
        "`0:?` `67:6e0abce`, evaluated by `6e0abce`")
    assert campaign.code_cell({"commit": "6e0abce84283", "training_parts": parts[1:]}) == (
        "`6e0abce`")

    assert campaign.table_row(b, "two runs at once") == (
        "| `table2/gst-liu-sf-s1` | 0.912 | 6 50 | 12.0 min, 1.5 min (two runs at once) | "
        "`0123456` |")


def test_docs_rows_go_at_the_end_of_the_campaign_table_once_and_the_count_follows():
    text = ("# Results\n\n## The reproduction campaign (`results/paper_cpu/`, the `cpu` preset): "
            "3 of 66 runs\nintro\n\n| run | SR |\n|---|---|\n| `table1/a-s0` | 0.9 |"
            "\n\n**Code versions.** text\n\n| `table1/a-s0` | other table |\n")
    rows = ["| `table1/a-s0` | 0.9 |", "| `table2/b-s1` | 0.5 |"]
    out = campaign.docs_with_rows(text, rows, 4)
    assert out == text.replace("3 of 66", "4 of 66").replace(
        "| 0.9 |\n\n**Code", "| 0.9 |\n| `table2/b-s1` | 0.5 |\n\n**Code")
    assert campaign.docs_with_rows(out, rows, 4) == out  # idempotent
    assert campaign.unlisted_rows(text, rows) == rows[1:] and not campaign.unlisted_rows(out, rows)
    with pytest.raises(ValueError, match="Code versions"):
        campaign.docs_with_rows("# Results\n| `x` |\n", rows, 4)


def test_lanes_run_a_snapshot_of_head_writing_to_this_checkouts_results(monkeypatch, tmp_path):
    import subprocess

    def git(*args):
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
                       cwd=tmp_path, check=True, capture_output=True)

    monkeypatch.setattr(campaign, "ROOT", tmp_path)
    monkeypatch.setattr(campaign, "RESULTS", tmp_path / "results")
    (tmp_path / "code.py").write_text("A = 1\n")
    done = tmp_path / "results" / "paper_cpu" / "table1" / "x"
    done.mkdir(parents=True)
    (done / "COMPLETE").write_text("{}")
    git("init", "-q")
    git("add", ".")
    git("commit", "-qm", "c")
    dest = campaign.snapshot()
    assert dest.parent == tmp_path / ".campaign" and (dest / "code.py").read_text() == "A = 1\n"
    link = dest / "results" / "paper_cpu"
    assert link.is_symlink() and link.resolve() == (tmp_path / "results" / "paper_cpu").resolve()
    (link / "table1" / "y").mkdir()  # a run started by a lane lands in this checkout
    assert (tmp_path / "results" / "paper_cpu" / "table1" / "y").is_dir()
    assert campaign.snapshot() == dest  # one per commit
    (tmp_path / "code.py").write_text("A = 2\n")  # edited here: not in the snapshot
    (done / "COMPLETE").write_text('{"x": 1}')  # results do not count
    assert campaign.unsnapshotted_changes() == ["code.py"]
    assert (dest / "code.py").read_text() == "A = 1\n"


def test_a_run_held_by_a_live_process_is_running_and_not_handed_out(monkeypatch, tmp_path):
    import os
    import socket

    monkeypatch.setattr(campaign, "RESULTS", tmp_path)
    _defaults(monkeypatch)
    runs = campaign.campaign()
    by_name = {(r.grid, r.name): r for r in runs}
    live, stale = by_name["table1", "constvel-liu-orca-s2"], by_name["table1", "gst-liu-orca-s2"]
    for r in (live, stale):
        _fake_run(tmp_path, r, frames=3000)
    (live.dir / ".lock").write_text(f"{socket.gethostname()} {os.getpid()}")
    (stale.dir / ".lock").write_text(f"{socket.gethostname()} 999999999")  # no such process
    assert (live.status, stale.status) == ("running", "partial")
    handed = [r for lane in campaign.next_part(runs, hours=3.0, jobs=2) for r in lane]
    assert stale in handed and live not in handed
    assert handed[0] == stale  # the interrupted run resumes first


def test_runs_queued_in_a_live_lane_are_not_handed_out(monkeypatch, tmp_path):
    import os
    import socket

    monkeypatch.setattr(campaign, "RESULTS", tmp_path)
    _defaults(monkeypatch)
    runs = campaign.campaign()
    logs = tmp_path / "lanes"
    logs.mkdir()
    first = campaign.next_part(runs, hours=1.0, jobs=1)[0]
    (logs / "lane0-1.runs").write_text("".join(f"{campaign.run_key(r)}\n" for r in first))
    (logs / "lane0-1.pid").write_text(f"{socket.gethostname()} {os.getpid()}")  # live
    (logs / "lane1-1.runs").write_text(f"{campaign.run_key(runs[-1])}\n")
    (logs / "lane1-1.pid").write_text(f"{socket.gethostname()} 999999999")  # a finished lane
    waiting = campaign.queued(logs)
    assert waiting == {campaign.run_key(r) for r in first}
    handed = [r for lane in campaign.next_part(runs, hours=3.0, jobs=2, skip=waiting)
              for r in lane]
    assert handed and not set(first) & set(handed)
    assert handed[0] == runs[len(first)]  # the next run in campaign order
    assert campaign.queued(tmp_path / "no-logs") == set()
