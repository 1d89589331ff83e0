"""Progress of long loops (training updates, test episodes): a tqdm bar on a terminal; without
one (output redirected to a log) a plain line now and then, so a log is not flooded with bar
redraws. Both show the rate and an estimate of the time left."""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO

LINES = 20  # lines per loop when there is no terminal (about one per 5%)
MIN_LINE_S = 10.0  # ... and at most one per this many seconds
QUIET_S = 30.0  # `Progress.refresh` prints when nothing was printed for this long


def eta_text(seconds: float) -> str:
    """``1:02:03`` / ``2:03`` for a number of seconds; ``?`` when unknown."""
    if not seconds >= 0 or seconds == float("inf"):
        return "?"
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """``update(n, **postfix)`` as tqdm's; ``eta`` overrides the rate-based estimate (e.g. an
    evaluation that knows its remaining steps better than its finished episodes do)."""

    def __init__(self, total: int, *, desc: str, unit: str, initial: int = 0,
                 stream: TextIO | None = None, tty: bool | None = None) -> None:
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.total, self.n, self.desc, self.unit = int(total), int(initial), desc, unit
        self.t0, self.n0 = time.perf_counter(), int(initial)
        self._next_n = self.n + max(1, self.total // LINES)
        self._next_t = self.t0 + MIN_LINE_S
        self.postfix: dict[str, Any] = {}
        self.bar = None
        if self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=initial, desc=desc, unit=unit,
                            dynamic_ncols=True, file=self.stream)

    def update(self, n: int = 1, eta: float | None = None, **postfix: Any) -> None:
        self.n += n
        self.postfix.update(postfix)
        if self.bar is not None:
            if eta is not None:
                postfix = {**postfix, "ETA": eta_text(eta)}
            self.bar.update(n)
            if postfix:
                self.bar.set_postfix(postfix, refresh=False)
            return
        now = time.perf_counter()
        if self.n >= self.total or (self.n >= self._next_n and now >= self._next_t):
            self._next_n = self.n + max(1, self.total // LINES)
            self._next_t = now + MIN_LINE_S
            self._line(now, eta)

    def refresh(self, eta: float | None = None, **postfix: Any) -> None:
        """Show a new estimate (and postfix) without advancing: on the bar, or (no terminal)
        a line when nothing was printed for `QUIET_S`."""
        self.postfix.update(postfix)
        if self.bar is not None:
            self.bar.set_postfix({**postfix, **({"ETA": eta_text(eta)} if eta is not None
                                                else {})})
            return
        now = time.perf_counter()
        if now >= self._next_t + QUIET_S - MIN_LINE_S:
            self._next_t = now + MIN_LINE_S
            self._line(now, eta)

    def _line(self, now: float, eta: float | None) -> None:
        done = self.n - self.n0
        elapsed = now - self.t0
        rate = done / elapsed if elapsed > 0 else float("nan")
        if eta is None:
            eta = (self.total - self.n) / rate if rate > 0 else float("nan")
        extra = "".join(f", {k} {v}" for k, v in self.postfix.items())
        pct = 100.0 * self.n / self.total if self.total else 100.0
        print(f"[crowdrl] {self.desc}: {self.n}/{self.total} {self.unit} ({pct:.0f}%), "
              f"{eta_text(elapsed)} elapsed, ETA {eta_text(eta)}{extra}", file=self.stream,
              flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
