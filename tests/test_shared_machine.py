"""Running on a shared or small machine (issue #32, items 7, 9, 11): thread choice, the
oversubscription warning, progress with an ETA that does not flood a redirected log."""

from __future__ import annotations

import io
import math

import pytest

from crowdrl.machine import oversubscription, parallel_threads
from crowdrl.progress import LINES, Progress, eta_text


def test_parallel_runs_split_the_cores():
    assert parallel_threads(2, cores=2) == 1
    assert parallel_threads(-1, cores=16) == 1  # joblib's n_jobs=-1: one job per core
    assert parallel_threads(4, cores=16) == 4
    assert parallel_threads(8, cores=4) == 1  # never 0


def test_oversubscription_is_one_line_naming_the_fix():
    assert oversubscription(2, 0.1, 2) is None  # alone on the machine
    assert oversubscription(1, 1.2, 2) is None  # two single-thread runs on 2 cores
    msg = oversubscription(2, 2.0, 2)
    assert msg is not None and "\n" not in msg
    assert "load 2.0" in msg and "2 torch thread(s) on 2 core(s)" in msg
    assert "train.threads=1" in msg


def test_eta_text():
    assert eta_text(75) == "1:15" and eta_text(3725) == "1:02:05"
    assert eta_text(math.nan) == "?" and eta_text(math.inf) == "?"


def test_progress_without_a_terminal_prints_a_few_lines_with_an_eta(monkeypatch):
    import crowdrl.progress as P

    monkeypatch.setattr(P, "MIN_LINE_S", 0.0)
    out = io.StringIO()
    p = Progress(1000, desc="run", unit="upd", stream=out, tty=False)
    for _ in range(1000):
        p.update(1, SR="0.50")
    p.close()
    lines = out.getvalue().splitlines()
    assert LINES - 1 <= len(lines) <= LINES + 1  # about one per 5%, not one per update
    assert lines[-1].startswith("[crowdrl] run: 1000/1000 upd (100%)")
    assert "ETA 0:00" in lines[-1] and "SR 0.50" in lines[-1]
    assert "\r" not in out.getvalue()  # no bar redraws in a log


def test_progress_on_a_terminal_is_a_tqdm_bar():
    out = io.StringIO()
    p = Progress(10, desc="run", unit="upd", stream=out, tty=True)
    p.update(3, eta=65.0)
    assert p.bar is not None and p.bar.n == 3
    p.close()
    assert "ETA=1:05" in out.getvalue()


def test_evaluation_eta_is_there_before_any_episode_ends():
    import torch

    from crowdrl.evaluate import _EtaEstimate

    now = [0.0]
    e = _EtaEstimate(500, max_steps=200, clock=lambda: now[0])
    assert math.isnan(e.seconds())
    e.step(100)
    now[0] = 1.0
    # no episode finished yet: 100 of at most 500 x 200 env-steps in 1 s
    assert e.seconds() == pytest.approx(999.0)
    e.finished({"steps": torch.tensor([50.0] * 100)})
    for _ in range(49):
        e.step(100)
    now[0] = 10.0
    # 5000 of the 500 x 50 expected env-steps in 10 s: 40 s left
    assert e.seconds() == pytest.approx(40.0)
