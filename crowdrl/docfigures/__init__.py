"""Scripts that draw the figures of docs/ (reward shapes, training curves) from the library."""

from __future__ import annotations

from pathlib import Path


def save(fig, out: Path, dpi: int = 90) -> Path:
    """Lay out ``fig``, write it to ``out`` (parents created) and close it; returns ``out``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
