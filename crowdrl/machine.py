"""What machine a number was measured on (benchmark JSONs and run records name it: the CPUs of
the machines this project runs on differ ~1.5x)."""

from __future__ import annotations

import platform
from pathlib import Path
from typing import Any


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; else what ``platform`` knows)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info() -> dict[str, Any]:
    """CPU model, torch threads, versions and native backends of this process."""
    import torch

    from crowdrl._native import native_status

    return {"cpu": cpu_model(), "threads": torch.get_num_threads(), "torch": torch.__version__,
            "python": platform.python_version(), "native": native_status(build=False),
            "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None}
