"""The experiment grid end to end: Hydra multirun, skip/resume, report, bad input."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
FAST = ["train=smoke", "eval.num_cases=6", "eval.batch_size=6", "env.num_humans=5",
        "train.threads=1"]


def _run(*args, check=True):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    out = subprocess.run([sys.executable, "-m", "crowdrl.run", *args], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=900)
    if check and out.returncode != 0:
        raise AssertionError(f"crowdrl.run failed:\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}")
    return out


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """The user's command at smoke budget: 2 methods x 2 rewards x 1 seed."""
    res = tmp_path_factory.mktemp("results")
    out = _run("-m", "method=constvel,nopred", "reward=tgrf,liu", "seed=0", *FAST,
               "train.checkpoint_series=3", f"results_dir={res}", "sweep=grid")
    return res / "grid", out


def test_multirun_writes_every_run(grid):
    sweep, _ = grid
    runs = sorted(p.name for p in sweep.iterdir() if (p / "config.yaml").exists())
    assert runs == ["constvel-liu-orca-s0", "constvel-tgrf-orca-s0", "nopred-liu-orca-s0",
                    "nopred-tgrf-orca-s0"]
    for r in runs:
        d = sweep / r
        for f in ("config.yaml", "progress.csv", "curve.csv", "eval.json", "episodes.csv",
                  "model.pt", "COMPLETE", "checkpoints/last.pt"):
            assert (d / f).exists(), f"{r}/{f}"
        ev = json.loads((d / "eval.json").read_text())
        assert ev["schema_version"] == 1 and ev["num_cases"] == 6
        cfg = yaml.safe_load((d / "config.yaml").read_text())
        assert cfg["method"]["name"] == r.split("-")[0]
        # the checkpoint series: 3 kept copies, each evaluated; the last row is the final model
        assert len(list((d / "checkpoints").glob("u*.pt"))) == 3
        series = (d / "checkpoint_evals.csv").read_text().splitlines()
        assert series[0] == "update,frames,cases,SR,CR,TR,NT,PL,PL_ref,ITR,SD"
        assert len(series) == 4
        last = dict(zip(series[0].split(","), series[-1].split(","), strict=True))
        assert int(last["update"]) == 3 and int(last["cases"]) == 6
        assert float(last["SR"]) == ev["SR"] and float(last["PL_ref"]) == ev["PL_ref"]
        marker = json.loads((d / "COMPLETE").read_text())
        assert set(marker["native"]) == {"attn", "gru", "gst", "lidar", "orca", "scenario", "sf"}


def test_the_in_memory_evaluation_is_model_pt_s(grid):
    """The run evaluates the policy it just trained; model.pt read back gives the same eval."""
    import torch

    from crowdrl.evaluate import evaluate
    from crowdrl.policy import load

    sweep, _ = grid
    d = sweep / "constvel-tgrf-orca-s0"
    saved = json.loads((d / "eval.json").read_text())
    policy = load(d)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the run (train.threads=1): the same float reduction order
    try:
        again = evaluate(policy.step, lambda n: policy.make_env(n, phase="test"), num_cases=6,
                         batch_size=6, progress=False).summary
    finally:
        torch.set_num_threads(threads)
    for k in ("SR", "CR", "TR", "NT", "PL", "ITR"):
        assert again[k] == saved[k], k


def test_a_single_run_renders_a_test_episode_into_its_report(tmp_path):
    """The main job (no -m): <run>/episode.gif, an animated GIF of test case 0, embedded in the
    sweep's report.md."""
    from PIL import Image

    _run(*FAST, f"results_dir={tmp_path}", "sweep=single")
    run = tmp_path / "single" / "constvel-tgrf-orca-s0"
    with Image.open(run / "episode.gif") as gif:
        assert gif.is_animated and gif.n_frames > 2
    md = (tmp_path / "single" / "report" / "report.md").read_text()
    assert "### A test episode" in md
    assert "](figures/episode_constvel-tgrf-orca-s0.gif)" in md
    assert (tmp_path / "single" / "report" / "figures" / "episode_constvel-tgrf-orca-s0.gif"
            ).exists()


def test_multirun_builds_the_report(grid):
    sweep, out = grid
    report = sweep / "report" / "report.md"
    assert report.exists()
    # a grid of one's own: the neutral report (a summary per group), not the paper's tables
    table = (sweep / "report" / "tables" / "summary.csv").read_text()
    assert "constvel" in table and "nopred" in table
    assert not (sweep / "report" / "tables" / "table1_orca.csv").exists()
    assert "Const vel + HH Attn" in report.read_text()  # the paper's names (experiment.report)


def test_rerun_skips_finished_runs(grid):
    sweep, _ = grid
    marker = sweep / "constvel-tgrf-orca-s0" / "COMPLETE"
    before = marker.read_text()
    mtime = (sweep / "constvel-tgrf-orca-s0" / "model.pt").stat().st_mtime
    out = _run("method=constvel", "reward=tgrf", "seed=0", *FAST,
               f"results_dir={sweep.parent}", "sweep=grid", "report=false")
    assert "finished, skipped" in out.stdout
    assert marker.read_text() == before
    assert (sweep / "constvel-tgrf-orca-s0" / "model.pt").stat().st_mtime == mtime


def test_interrupted_run_is_resumed(grid):
    sweep, _ = grid
    d = sweep / "nopred-liu-orca-s0"
    (d / "COMPLETE").unlink()
    (d / "model.pt").unlink()
    out = _run("method=nopred", "reward=liu", "seed=0", *FAST, f"results_dir={sweep.parent}",
               "sweep=grid", "report=false")
    assert "resuming" in out.stdout
    marker = json.loads((d / "COMPLETE").read_text())
    # its checkpoint was final: the resumed call trained nothing, so no new training part
    assert [p["from_update"] for p in marker["training_parts"]] == [0]


def test_different_config_is_refused_and_nothing_written(grid):
    sweep, _ = grid
    d = sweep / "constvel-liu-orca-s0"
    before = {p: p.stat().st_mtime for p in d.rglob("*") if p.is_file()}
    out = _run("method=constvel", "reward=liu", "seed=0", *FAST, "reward.r_col=-5",
               f"results_dir={sweep.parent}", "sweep=grid", "report=false", check=False)
    assert out.returncode != 0
    assert "different config" in out.stderr + out.stdout
    assert "reward.r_col" in out.stderr + out.stdout
    after = {p: p.stat().st_mtime for p in d.rglob("*") if p.is_file()}
    assert before == after


def test_a_renamed_preset_keeps_its_runs_but_other_values_do_not():
    from crowdrl.experiment.spec import comparable, record_diff

    old = {"seed": 0, "train": {"name": "cpu", "lr": 3e-4, "total_env_steps": 4}}
    renamed = {"seed": 0, "train": {"name": "cpu_v1", "lr": 3e-4, "total_env_steps": 4}}
    assert record_diff(comparable(old), comparable(renamed)) == []
    other = {"seed": 0, "train": {"name": "cpu", "lr": 1e-3, "total_env_steps": 4}}
    assert record_diff(comparable(old), comparable(other)) == [
        "train.lr: existing 0.0003 != requested 0.001"]


def test_unknown_option_and_unwritable_dir(tmp_path):
    out = _run("method=foo", check=False)
    assert out.returncode != 0 and "method/foo" in out.stderr
    # a results_dir below a regular file can never be created, even by root
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    out = _run(*FAST, f"results_dir={blocker / 'results'}", check=False)
    assert out.returncode != 0 and "not writable" in out.stderr + out.stdout


def test_submitit_local_launcher(tmp_path):
    """The Slurm path (hydra-submitit-launcher) exercised locally through submitit_local."""
    _run("-m", "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=10",
         "method=constvel", "reward=tgrf", *FAST, f"results_dir={tmp_path}", "sweep=sub")
    run = tmp_path / "sub" / "constvel-tgrf-orca-s0"
    assert (run / "COMPLETE").exists() and (run / "eval.json").exists()
    assert (tmp_path / "sub" / "report" / "report.md").exists()


def test_damaged_checkpoint_on_resume_is_one_line(tmp_path):
    """A truncated checkpoint: the run stops before training with one line naming the file and
    what to do, no traceback; the checkpoint is left alone."""
    _run(*FAST, f"results_dir={tmp_path}", "report=false")
    d = tmp_path / "default" / "constvel-tgrf-orca-s0"
    ckpt = d / "checkpoints" / "last.pt"
    ckpt.write_bytes(ckpt.read_bytes()[:100])
    (d / "COMPLETE").unlink()
    env = {k: v for k, v in os.environ.items() if k not in ("HYDRA_FULL_ERROR", "CROWDRL_DEBUG")}
    out = subprocess.run([sys.executable, "-m", "crowdrl.run", *FAST, f"results_dir={tmp_path}",
                          "report=false"], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    line = out.stderr.strip().splitlines()[-1]
    assert line.startswith(f"crowdrl.run: error: {ckpt} is unreadable")
    assert "delete it to start this run over" in line and "weights_only" not in line
    assert len(ckpt.read_bytes()) == 100


def test_run_folder_in_use_is_refused_and_a_stale_lock_taken_over(grid):
    """A second process on a run being trained stops with one line; a lock left by a dead
    process does not block the run."""
    import socket

    sweep, _ = grid
    d = sweep / "constvel-liu-orca-s0"
    (d / "COMPLETE").unlink()
    args = ("method=constvel", "reward=liu", "seed=0", *FAST, f"results_dir={sweep.parent}",
            "sweep=grid", "report=false")
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    try:
        (d / ".lock").write_text(f"{socket.gethostname()} {holder.pid}")
        out = _run(*args, check=False)
        assert out.returncode == 2 and "Traceback" not in out.stderr
        line = out.stderr.strip().splitlines()[-1]
        assert f"is being run by process {holder.pid}" in line and str(d / ".lock") in line
        assert not (d / "COMPLETE").exists()
    finally:
        holder.kill()
        holder.wait()
    out = _run(*args)  # the holder is gone: its lock is stale
    assert (d / "COMPLETE").exists() and not (d / ".lock").exists()


def test_exclusive_lock_rules(tmp_path):
    import socket

    from crowdrl.io import LockHeld, exclusive_lock

    lock = tmp_path / "r" / ".lock"
    with exclusive_lock(lock, "run r"):
        assert lock.read_text() == f"{socket.gethostname()} {os.getpid()}"
        with pytest.raises(LockHeld, match="already running in this process"):
            with exclusive_lock(lock, "run r"):
                pass
    assert not lock.exists()
    lock.write_text("another-host 1")
    with pytest.raises(LockHeld, match="process 1 on another-host"):
        with exclusive_lock(lock, "run r"):
            pass
    lock.write_text("")  # killed while writing the lock: stale
    with exclusive_lock(lock, "run r"):
        pass


def test_evaluate_cli_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_text("not a checkpoint")
    out = subprocess.run([sys.executable, "-m", "crowdrl.evaluate", str(bad), "--cases", "2"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.strip().startswith(f"python -m crowdrl.evaluate: error: {bad} is unreadable")


def test_tensorboard_logger_writes_event_files(tmp_path):
    """logger=tensorboard: progress, curve and checkpoint-series scalars in TensorBoard event
    files (offline), stepped by env-steps; the CSV files are written as always."""
    import contextlib

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    _run(*FAST, "train.checkpoint_series=2", "logger=tensorboard", f"results_dir={tmp_path}",
         "report=false")
    d = tmp_path / "default" / "constvel-tgrf-orca-s0"
    assert (d / "progress.csv").exists() and (d / "checkpoint_evals.csv").exists()
    tags, steps, hparams = set(), {}, {}
    for f in (d / "tensorboard").rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(f))
        acc.Reload()
        assert acc.Tags()["scalars"], f"{f.name} is an empty event file"
        for t in acc.Tags()["scalars"]:
            tags.add(t)
            steps.setdefault(t, []).extend(e.step for e in acc.Scalars(t))
        with contextlib.suppress(KeyError):  # only the file with the hyperparameters has it
            hparams.update(acc.PluginTagToContent("hparams"))
    assert {"train/SR", "train/loss_critic", "eval/SR", "checkpoints/SR"} <= tags
    # the run's config as hyperparameters, with its final test metrics
    assert "final/SR" in tags and "_hparams_/session_start_info" in hparams
    assert b"train.lr" in hparams["_hparams_/session_start_info"]
    assert sorted(steps["train/SR"]) == [80, 160, 240]  # env-steps of updates 1, 2, 3
    assert sorted(steps["checkpoints/SR"]) == [160, 240]  # updates round(1.5) = 2 and 3
    out = _run("logger=neptune", f"results_dir={tmp_path}", check=False)
    assert out.returncode == 2 and "logger='neptune' is not one of" in out.stderr


def test_code_commit_ignores_results_but_not_code(tmp_path: Path) -> None:
    """+dirty names changed code; changed run outputs under results/ do not count."""
    import shutil

    from crowdrl import io as cio

    repo = tmp_path / "repo"
    pkg = repo / "crowdrl"
    pkg.mkdir(parents=True)
    shutil.copy(cio.__file__, pkg / "io.py")
    (repo / "results").mkdir()
    (repo / "results" / "r.csv").write_text("a\n")
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run(["git", "init", "-q"], cwd=repo, check=True)
    subprocess.run([*git, "add", "."], cwd=repo, check=True)
    subprocess.run([*git, "commit", "-qm", "x"], cwd=repo, check=True)
    code = "import sys; sys.path.insert(0, '.'); from crowdrl.io import code_commit; " \
           "print(code_commit())"

    def commit() -> str:
        return subprocess.run([sys.executable, "-c", code], cwd=repo, capture_output=True,
                              text=True, check=True).stdout.strip()

    clean = commit()
    assert len(clean) == 40
    (repo / "results" / "r.csv").write_text("b\n")
    assert commit() == clean
    (pkg / "io.py").write_text((pkg / "io.py").read_text() + "\n# changed\n")
    assert commit() == clean + "+dirty"


def test_multirun_meeting_a_held_run_folder_says_one_line_and_goes_on(tmp_path):
    """In a grid, a run folder held by another live process is one line on stderr (no Hydra
    traceback), the other runs train, and the sweep exits 2."""
    import socket

    held = tmp_path / "g" / "nopred-tgrf-orca-s0"
    held.mkdir(parents=True)
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    try:
        (held / ".lock").write_text(f"{socket.gethostname()} {holder.pid}")
        out = _run("-m", "method=nopred,constvel", "seed=0", *FAST, f"results_dir={tmp_path}",
                   "sweep=g", "report=false", check=False)
    finally:
        holder.kill()
        holder.wait()
    assert out.returncode == 2 and "Traceback" not in out.stderr
    errors = [ln for ln in out.stderr.splitlines() if ln.startswith("crowdrl.run: error")]
    assert len(errors) == 1 and f"is being run by process {holder.pid}" in errors[0]
    assert "1 run(s) of the sweep stopped with an error" in out.stderr
    assert (tmp_path / "g" / "constvel-tgrf-orca-s0" / "COMPLETE").exists()
    assert not (held / "COMPLETE").exists()
