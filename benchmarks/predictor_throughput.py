"""GST inference throughput: time of one ``predict_positions`` call for B envs x N humans.

Mean decoding (``sampling=False``) in eval mode under ``torch.inference_mode``, the env path.
``--backend`` picks ``GST.backend`` (auto | torch | native; several are timed in one run).
Prints one JSON document (versions, machine, per-B timings); ``--out`` also writes it to a file.

    python benchmarks/predictor_throughput.py --batch-sizes 1 64 1024 --threads 2 \
        --backend torch native
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

import crowdrl
from crowdrl._native import native_status
from crowdrl.machine import cpu_model
from crowdrl.predict.gst import GST, GSTConfig
from crowdrl.predict.gst_data import predict_positions
from crowdrl.predict.gst_io import load_gst


def versions() -> dict[str, str]:
    """Library versions that matter for the timing."""
    out = {"python": platform.python_version(), "torch": torch.__version__,
           "numpy": np.__version__, "crowdrl": crowdrl.__version__}
    for name in ("tensordict", "torchrl"):
        try:
            out[name] = __import__(name).__version__
        except ImportError:
            out[name] = "missing"
    return out


def make_history(b: int, n: int, m: int, visible_fraction: float, device: torch.device,
                 dtype: torch.dtype, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Constant-velocity humans with random detections (the last two steps of visible humans)."""
    g = torch.Generator().manual_seed(seed)
    start = torch.rand(b, 1, n, 2, generator=g) * 12 - 6
    vel = torch.randn(b, 1, n, 2, generator=g) * 0.25
    pos = start + vel * torch.arange(m, dtype=torch.float32).view(1, m, 1, 1)
    vis = torch.rand(b, 1, n, generator=g).expand(b, m, n) < visible_fraction
    return pos.to(device, dtype), vis.to(device)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_call(model: GST, pos: torch.Tensor, vis: torch.Tensor, repeats: int, warmup: int,
              max_seconds: float) -> list[float]:
    """Wall-clock seconds of each timed call (after warm-up)."""
    device = pos.device
    times: list[float] = []
    with torch.inference_mode():
        for _ in range(warmup):
            predict_positions(model, pos, vis)
        _sync(device)
        budget_end = time.perf_counter() + max_seconds
        while len(times) < repeats and (len(times) < 3 or time.perf_counter() < budget_end):
            t0 = time.perf_counter()
            predict_positions(model, pos, vis)
            _sync(device)
            times.append(time.perf_counter() - t0)
    return times


def run(args: argparse.Namespace) -> dict:
    torch.set_num_threads(args.threads)
    device = torch.device(args.device if args.device != "auto"
                          else ("cuda" if torch.cuda.is_available() else "cpu"))
    dtype = getattr(torch, args.dtype)
    torch.manual_seed(0)
    model = load_gst(args.weights, device) if args.weights else GST(GSTConfig()).to(device).eval()
    model = model.to(dtype)
    cfg = model.config
    rows = []
    native = None
    if any(be != "torch" for be in args.backend):
        from crowdrl.predict import gst_native

        native = gst_native.native_available()
        if "native" in args.backend and not native:
            raise SystemExit(f"native GST backend unavailable: {gst_native.native_error}")
    for b in args.batch_sizes:
        pos, vis = make_history(b, args.humans, cfg.obs_len, args.visible_fraction, device, dtype)
        for backend in args.backend:
            model.backend = backend
            t = time_call(model, pos, vis, args.repeats, args.warmup, args.max_seconds)
            med = statistics.median(t)
            rows.append({
                "backend": backend, "batch": b, "humans": args.humans, "calls": len(t),
                "min_ms": 1e3 * min(t), "median_ms": 1e3 * med,
                "mean_ms": 1e3 * statistics.fmean(t),
                "predictions_per_s": b * args.humans / med,  # one K-step trajectory per human
                "env_steps_per_s": b / med,
            })
            print(f"{backend:>6s} B={b:5d}: median {1e3 * med:9.3f} ms, min {1e3 * min(t):9.3f} "
                  f"ms, {b * args.humans / med:12.0f} predictions/s", file=sys.stderr)
    machine = {"platform": platform.platform(), "cpu": cpu_model(), "threads": args.threads,
               "device": str(device)}
    if device.type == "cuda":
        machine["gpu"] = torch.cuda.get_device_name(device)
    return {
        "benchmark": "gst_predict_positions", "versions": versions(), "machine": machine,
        "native": native_status(),
        "config": {"dtype": args.dtype, "visible_fraction": args.visible_fraction,
                   "obs_len": cfg.obs_len, "pred_len": cfg.pred_len,
                   "weights": str(args.weights) if args.weights else "random-init",
                   "backend": args.backend, "native_available": native},
        "results": rows,
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64, 1024])
    p.add_argument("--humans", type=int, default=20)
    p.add_argument("--visible-fraction", type=float, default=1.0,
                   help="fraction of humans detected (1.0 = worst case, everyone predicted)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", default="auto", help="auto | cpu | cuda[:i]")
    p.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--max-seconds", type=float, default=10.0, help="time budget per batch size")
    p.add_argument("--backend", nargs="+", default=["auto"], choices=["auto", "torch", "native"],
                   help="GST.backend; several are timed one after the other for each B")
    p.add_argument("--weights", type=Path, default=None, help="a save_gst checkpoint (optional)")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = p.parse_args(argv)
    report = run(args)
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
