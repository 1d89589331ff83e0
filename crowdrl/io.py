"""File writes that never leave a half-written file under the final name, and the code commit.

Every run output goes through `atomic_write`: the content is written to a fresh hidden temp file
in the destination folder, then ``os.replace``'d onto the name (atomic on POSIX), and the temp
file is removed if anything fails. A crash or Ctrl-C leaves the old file or the new one, never a
truncated one.
"""

from __future__ import annotations

import contextlib
import csv
import os
import shutil
import socket
import subprocess
import sys
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


class LockHeld(RuntimeError):
    """Another live process holds the lock (the message names it)."""


def notice(message: str) -> None:
    """Tell the user about a setting the code adjusted or ignored, on stderr: stdout carries a
    run's results and status lines (and a benchmark's JSON)."""
    print(f"[crowdrl] {message}", file=sys.stderr, flush=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def lock_holder(path: str | os.PathLike) -> tuple[str, int] | None:
    """``(host, pid)`` of the process holding an `exclusive_lock` file, if it is alive (any
    process on another host counts as alive: its liveness cannot be checked); None when there
    is no lock, or its process is gone, or the file is unreadable (a writer killed mid-write)."""
    try:
        host, pid = Path(path).read_text().split()
        pid_n = int(pid)
    except (OSError, ValueError):
        return None
    return (host, pid_n) if host != socket.gethostname() or _pid_alive(pid_n) else None


@contextlib.contextmanager
def exclusive_lock(path: str | os.PathLike, what: str) -> Iterator[Path]:
    """Hold ``path`` (created exclusively, holding ``host pid``) for the ``with`` block.

    A lock left by a dead process on this host is taken over; one held by a live process, or by
    any process on another host (its liveness cannot be checked), raises `LockHeld` naming it
    and the file to remove if that process is gone.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    me = f"{socket.gethostname()} {os.getpid()}"
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            holder = lock_holder(path)
            if holder == (socket.gethostname(), os.getpid()):
                raise LockHeld(f"{what} is already running in this process") from None
            if holder is not None:
                raise LockHeld(f"{what} is being run by process {holder[1]} on {holder[0]}; "
                               f"if that process is gone, remove {path}") from None
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
            continue
        with os.fdopen(fd, "w") as f:
            f.write(me)
        break
    else:
        raise LockHeld(f"{what}: could not take {path}")
    try:
        yield path
    finally:
        with contextlib.suppress(FileNotFoundError):
            if path.read_text() == me:
                path.unlink()


def temp_path(path: Path) -> Path:
    """A fresh hidden temp name next to ``path`` (same folder, so the rename is atomic)."""
    return path.with_name(f".{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp{path.suffix}")


def atomic_write(path: str | os.PathLike, write: Callable[[Path], Any]) -> Path:
    """Call ``write(tmp)`` to create a temp file, then move it onto ``path``; returns ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    def write(tmp: Path) -> None:
        with open(tmp, "x", encoding="utf-8") as f:
            f.write(text)
    return atomic_write(path, write)


def torch_bytes(obj: Any) -> bytes:
    """``torch.save(obj)`` as bytes. Saved to memory, the zip's records are named ``archive/``
    (saved to a file, torch names them after the file, here a random temp name), so equal
    contents give byte-identical files."""
    import io

    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def save_torch_atomic(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save(obj)`` to ``path`` atomically; equal contents give equal bytes."""
    data = torch_bytes(obj)

    def write(tmp: Path) -> None:
        with open(tmp, "xb") as f:
            f.write(data)
    return atomic_write(path, write)


def copy_atomic(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Copy ``src`` to ``dst`` atomically (a partial copy never has the final name)."""
    return atomic_write(dst, lambda tmp: shutil.copyfile(src, tmp))


def _read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _write_rows(path: Path, header: list[str], rows: list[dict[str, Any]]) -> None:
    def write(tmp: Path) -> None:
        with tmp.open("x", newline="") as f:
            w = csv.DictWriter(f, fieldnames=header, restval="")
            w.writeheader()
            w.writerows(rows)
    atomic_write(path, write)


def append_csv(path: Path, row: dict[str, Any]) -> None:
    """Append a row; if it brings new columns, rewrite the file with the union of columns
    (atomically), so every row stays aligned with the header."""
    header: list[str] = []
    if path.exists():
        with path.open(newline="") as f:
            header = next(csv.reader(f), [])
    new_cols = [k for k in row if k not in header]
    if header and new_cols:
        header = header + new_cols
        _write_rows(path, header, _read_rows(path))
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=header or list(row), restval="")
        if not header:
            w.writeheader()
        w.writerow(row)


def truncate_csv(path: Path, max_update: int) -> None:
    """Drop rows logged after update ``max_update`` (a resumed run logs them again)."""
    if not path.exists():
        return
    rows = _read_rows(path)
    if rows:
        _write_rows(path, list(rows[0]), [r for r in rows if int(float(r["update"])) <= max_update])


def code_commit() -> str | None:
    """HEAD of the checkout holding this package, ``+dirty`` if tracked files outside
    ``results/`` differ from it (None outside a git checkout). Run outputs under ``results/``
    (e.g. a campaign checkout whose results folder links elsewhere) are not code."""
    cwd = Path(__file__).parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True, cwd=cwd).stdout.strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", ":(top)",
                                ":(top,exclude)results"], cwd=cwd).returncode
    except (OSError, subprocess.CalledProcessError):
        return None
    return head + ("+dirty" if dirty else "")


class UnreadableFile(ValueError):
    """A torch file that cannot be loaded; the message names it and what to do."""


def load_torch(path: str | os.PathLike, *, map_location: Any = "cpu", fix: str = "") -> Any:
    """``torch.load(path, weights_only=True)``, or `UnreadableFile` with one line: the file, the
    first line of torch's reason (without its hints about ``weights_only``) and ``fix``."""
    import torch

    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # truncated, not a torch file, unsafe pickle, ...
        reason = (str(exc).strip().splitlines() or [""])[0]
        for cut in (" Please file an issue", " (1) ", " In PyTorch 2.6"):
            reason = reason.split(cut)[0]
        reason = reason[:200].rstrip(" .:")
        raise UnreadableFile(f"{path} is unreadable ({type(exc).__name__}: {reason})"
                             + (f"; {fix}" if fix else "")) from None
