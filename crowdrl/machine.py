"""What machine a number was measured on (benchmark JSONs and run records name it: the CPUs of
the machines this project runs on differ ~1.5x)."""

from __future__ import annotations

import platform
from pathlib import Path
from typing import Any


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; else what ``platform`` knows) and the vector ISA
    torch's kernels use on it, e.g. ``"AMD EPYC (AVX512)"``: machines sold under one name differ
    in their vector units (an AMD EPYC with AVX-512 and one without run the kernels at other
    speeds and round differently)."""
    import torch

    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{name} ({torch.backends.cpu.get_cpu_capability()})"


def machine_info() -> dict[str, Any]:
    """CPU model, torch threads, versions and native backends of this process."""
    import torch

    from crowdrl._native import native_status

    return {"cpu": cpu_model(), "threads": torch.get_num_threads(), "torch": torch.__version__,
            "python": platform.python_version(), "native": native_status(build=False),
            "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None}


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS has one)."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def parallel_threads(n_jobs: int, cores: int | None = None) -> int:
    """Torch threads per run when ``n_jobs`` runs share the machine at once (joblib's
    ``n_jobs``; -1 = one per core): the cores split evenly, at least 1, so that the runs
    together never ask for more threads than there are cores."""
    cores = cores or usable_cores()
    jobs = cores if n_jobs < 0 else max(1, n_jobs)
    return max(1, cores // jobs)


def oversubscription(threads: int, load: float, cores: int) -> str | None:
    """One line when this process's ``threads`` and the machine's other ``load`` (runnable
    processes, the 1-minute load average) ask for more than its ``cores``; else None."""
    if threads + load <= cores + 0.5:  # half a core of slack: the load average lags and jitters
        return None
    return (f"the machine is oversubscribed: load {load:.1f} from other processes plus this "
            f"run's {threads} torch thread(s) on {cores} core(s); training will be several "
            "times slower than alone (set train.threads=1, run fewer at once, or wait; "
            "docs/training.md, 'Threads')")


def warn_if_oversubscribed(threads: int | None = None) -> str | None:
    """`oversubscription` of this process now, as a `crowdrl.io.notice` (returns the line)."""
    import os

    import torch

    from crowdrl.io import notice

    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # no load average (Windows)
        return None
    msg = oversubscription(threads or torch.get_num_threads(), load, usable_cores())
    if msg:
        notice(msg)
    return msg
