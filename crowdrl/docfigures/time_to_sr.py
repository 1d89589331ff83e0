"""Figure and table of a ``benchmarks/time_to_sr.py`` JSON: test SR against wall minutes per seed.

    python -m crowdrl.docfigures.time_to_sr docs/results/benchmarks/time_to_sr_amd_t2.json \
        --out docs/figures/time_to_sr_amd_t2.png [--table OUT.md]

The table has one row per seed: minutes and env-steps to the first evaluation at the target SR,
the final SR, env-steps/s; then the median, as the benchmark computes it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from crowdrl.docfigures import save  # noqa: E402


def _fmt(x, spec: str) -> str:
    return "never" if x is None else format(x, spec)


def table(doc: dict) -> str:
    """Markdown: seed, minutes / env-steps to the target, final SR, env-steps/s; the median."""
    t = doc["target_sr"]
    lines = [f"| seed | minutes to SR >= {t} | env-steps to SR >= {t} | final SR | env-steps/s |",
             "|---|---|---|---|---|"]
    for r in doc["runs"]:
        steps = None if r["env_steps_to_sr"] is None else r["env_steps_to_sr"] / 1e6
        steps_text = "never" if steps is None else f"{steps:.2f} M"
        lines.append(f"| {r['seed']} | {_fmt(r['minutes_to_sr'], '.1f')} | {steps_text} | "
                     f"{r['final_sr']:.3f} | "
                     f"{r['env_steps_per_s']:,.0f} |")
    med = doc["median_minutes_to_sr"]
    lines.append(f"| **median** | **{_fmt(med, '.1f')}** | | all >= {t}: "
                 f"{doc['all_final_sr_at_target']} | |")
    return "\n".join(lines) + "\n"


def plot(doc: dict, out: Path, budget_minutes: float = 10.0) -> Path:
    """SR on the evaluation cases against wall minutes (evaluations included), one line per
    seed, with the target SR and the time budget marked."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for r in doc["runs"]:
        mins = [p["wall_s"] / 60 for p in r["curve"]]
        ax.plot(mins, [p["SR"] for p in r["curve"]], marker="o", ms=3, label=f"seed {r['seed']}")
    ax.axhline(doc["target_sr"], c="k", ls="--", lw=0.8, label=f"SR {doc['target_sr']}")
    ax.axvline(budget_minutes, c="tab:red", ls=":", lw=0.8, label=f"{budget_minutes:g} min")
    ax.set_xlabel("wall minutes (training + evaluations)")
    ax.set_ylabel(f"SR ({doc['num_cases']} {doc['cases']} cases)")
    ax.set_ylim(0, 1)
    ax.set_title(f"{doc['method']} + TGRF, {doc['humans']}: {doc['cpu']}, "
                 f"{doc['threads']} threads", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    return save(fig, out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("json", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--table", type=Path, default=None)
    args = ap.parse_args()
    doc = json.loads(args.json.read_text())
    print(plot(doc, args.out))
    text = table(doc)
    print(text)
    if args.table is not None:
        args.table.write_text(text)


if __name__ == "__main__":
    main()
