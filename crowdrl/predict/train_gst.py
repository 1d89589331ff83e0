"""Train crowdrl's GST on simulator trajectories and export the shipped weights.

    python -m crowdrl.predict.train_gst humans=orca [epochs=N] [data=PATH] [out=PATH] [seed=0]

Arguments are ``key=value`` (Hydra style; keys: the fields of :class:`GSTTrainConfig`; ``--help``
lists them). ``init=WEIGHTS`` fine-tunes saved weights; ``pos_weight=W`` adds W x the error of
the mean positions (``pos_loss=ade``: Euclidean, ``mse``: squared) to the NLL. The data
file is collected first if it does not exist (:mod:`crowdrl.predict.collect`). Training follows
the CrowdNav-side GST script (``shared/reference/gst.md`` §3): masked bivariate NLL of the per-step
displacements, Adam lr 1e-3, StepLR every 25% of the epochs with gamma 0.3, 64 scenes per batch,
dropout on, mean decoding. Every epoch writes ``<run_dir>/checkpoint.pt`` (model, optimiser,
scheduler, RNG, history; a re-run resumes from it) and ``<run_dir>/log.csv``; the end exports the
best-validation-NLL model with ``save_gst`` to ``out`` (default ``crowdrl/assets/gst_<humans>.pt``)
plus the sidecar ``out.json`` that records how it was made.
"""

from __future__ import annotations

import copy
import csv
import json
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import torch
from torch import Tensor
from tqdm import tqdm

from crowdrl.io import save_torch_atomic
from crowdrl.predict.collect import (
    TrainBatch,
    WindowDataset,
    bucketed_batches,
    collect,
    default_data_path,
    git_commit,
    load_data,
    save_data,
    split_envs,
)
from crowdrl.predict.gst import GST, GSTConfig
from crowdrl.predict.gst_io import load_gst, read_gst_checkpoint, save_gst
from crowdrl.predict.gst_loss import gst_nll_loss, gst_position_error
from crowdrl.predict.gst_predictor import HUMAN_MODELS, gst_weights_path

CHECKPOINT = "checkpoint.pt"
LOG = "log.csv"
LOG_FIELDS = ("epoch", "train_loss", "val_nll", "val_pos", "val_ade", "val_fde", "lr", "seconds")
POS_LOSSES = ("ade", "mse")
REFERENCE_NLL = {"non_randomised": -6.80, "randomised": -3.70}  # gst.md §6, shipped CN++ GST
# keys that do not change what is trained (excluded from the resume check; the data file's
# contents are checked by fingerprint instead of by path)
RUN_ONLY = ("out", "run_dir", "data", "threads", "progress", "stop_after")


@dataclass
class GSTTrainConfig:
    """Everything a training run depends on (``key=value`` on the command line)."""

    humans: str = "orca"
    epochs: int = 8
    data: str = ""  # default data/gst_<humans>.pt
    out: str = ""  # default crowdrl/assets/gst_<humans>.pt
    run_dir: str = ""  # default data/gst_<humans>_run
    seed: int = 0
    envs: int = 32  # collection size if the data file is missing
    steps: int = 1500
    batch_size: int = 64
    lr: float = 1e-3
    gamma: float = 0.3
    val_frac: float = 0.2
    future: str = "present"
    goal_changes: str = "mask"
    max_batches: int = 0  # per epoch (random size-bucketed batches); 0 = all training windows
    threads: int = 1
    progress: bool = True
    stop_after: int = 0  # stop this invocation after that many epochs (0 = run to the end)
    init: str = ""  # start from these weights (a save_gst file: fine-tuning) instead of random
    pos_weight: float = 0.0  # loss = NLL + pos_weight * position error; 0 = the reference
    pos_loss: str = "ade"  # position error: "ade" (Euclidean, m) or "mse" (squared, m^2)

    def resolved(self) -> GSTTrainConfig:
        if self.humans not in HUMAN_MODELS:
            raise ValueError(f"humans={self.humans!r}; valid: {HUMAN_MODELS}")
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError("epochs and batch_size must be >= 1")
        if self.pos_weight < 0:
            raise ValueError(f"pos_weight must be >= 0, got {self.pos_weight}")
        if self.pos_loss not in POS_LOSSES:
            raise ValueError(f"pos_loss={self.pos_loss!r}; valid: {POS_LOSSES}")
        if self.init and not Path(self.init).is_file():
            raise ValueError(f"init={self.init!r}: no such weight file")
        c = copy.copy(self)
        c.data = c.data or str(default_data_path(c.humans))
        c.out = c.out or str(gst_weights_path(c.humans))
        c.run_dir = c.run_dir or str(Path("data") / f"gst_{c.humans}_run")
        return c

    def identity(self) -> dict[str, Any]:
        """The fields a checkpoint must match to be resumed."""
        return {k: v for k, v in asdict(self).items() if k not in RUN_ONLY}


def _parse_value(raw: str, like: Any) -> Any:
    if isinstance(like, bool):
        if raw.lower() in ("1", "true", "yes", "on"):
            return True
        if raw.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"expected a boolean, got {raw!r}")
    return type(like)(raw)


def parse_args(argv: list[str]) -> GSTTrainConfig:
    """``["humans=sf", "epochs=4"]`` -> GSTTrainConfig (unknown keys and bad values raise)."""
    defaults = GSTTrainConfig()
    known = {f.name for f in fields(GSTTrainConfig)}
    values: dict[str, Any] = {}
    for arg in argv:
        if arg in ("-h", "--help"):
            print(__doc__.strip() + "\n\nkeys and defaults: " + ", ".join(
                f"{f.name}={getattr(defaults, f.name)!r}" for f in fields(GSTTrainConfig)))
            raise SystemExit(0)
        key, sep, raw = arg.lstrip("+").partition("=")
        if not sep:
            raise ValueError(f"argument {arg!r} is not key=value (keys: {sorted(known)})")
        if key not in known:
            raise ValueError(f"unknown key {key!r}; valid: {sorted(known)}")
        try:
            values[key] = _parse_value(raw, getattr(defaults, key))
        except ValueError as e:
            raise ValueError(f"{key}={raw!r}: {e}") from None
    return GSTTrainConfig(**values)


# --------------------------------------------------------------------------------------------
# metrics
# --------------------------------------------------------------------------------------------
def ade_fde_sums(pred_disp: Tensor, b: TrainBatch) -> tuple[float, float, int]:
    """Summed ADE / FDE (m) of predicted displacements [W, N, K, 2] over humans whose whole
    future is a target (the reference's ``full`` humans), and their count."""
    full = b.loss_mask.all(-1)
    err = torch.linalg.vector_norm(pred_disp.cumsum(2) - b.target.cumsum(2), dim=-1)
    err = err[full]
    return float(err.mean(-1).sum()), float(err[:, -1].sum()), int(full.sum())


@torch.no_grad()
def evaluate_windows(model: GST, ds: WindowDataset, batch_size: int = 256,
                     pos_loss: str = "ade") -> dict[str, float]:
    """Validation NLL and position error (means over windows of each window's masked mean),
    ADE / FDE of the mean prediction, and the constant-velocity ADE / FDE on the same humans."""
    was = model.training
    model.eval()
    nll = pos = ade = fde = cv_ade = cv_fde = 0.0
    count = 0
    try:
        for idx in torch.argsort(ds.humans_seen, stable=True).split(batch_size):
            b = ds.batch(idx)
            params, _ = model(b.disp, b.rel)
            nll += float(gst_nll_loss(params, b.target, b.loss_mask)) * b.disp.shape[0]
            pos += float(gst_position_error(params, b.target, b.loss_mask,
                                            squared=pos_loss == "mse")) * b.disp.shape[0]
            a, f, n = ade_fde_sums(params[..., :2], b)
            cv = b.disp[:, -1, :, None].expand_as(b.target)  # last displacement, repeated
            ca, cf, _ = ade_fde_sums(cv, b)
            ade, fde, cv_ade, cv_fde, count = ade + a, fde + f, cv_ade + ca, cv_fde + cf, count + n
    finally:
        model.train(was)
    c, w = max(count, 1), max(len(ds), 1)
    return {"nll": nll / w, "pos": pos / w, "ade": ade / c, "fde": fde / c,
            "cv_ade": cv_ade / c, "cv_fde": cv_fde / c, "humans": count}


def training_loss(params: Tensor, b: TrainBatch, pos_weight: float = 0.0,
                  pos_loss: str = "ade") -> Tensor:
    """The objective: masked NLL, plus ``pos_weight`` x the position error when positive."""
    loss = gst_nll_loss(params, b.target, b.loss_mask)
    if pos_weight > 0:
        loss = loss + pos_weight * gst_position_error(params, b.target, b.loss_mask,
                                                      squared=pos_loss == "mse")
    return loss


def train_epoch(model: GST, opt: torch.optim.Optimizer, ds: WindowDataset, batch_size: int,
                gen: torch.Generator, max_batches: int = 0, progress: bool = False,
                desc: str = "", pos_weight: float = 0.0, pos_loss: str = "ade") -> float:
    """One pass over shuffled training windows; returns the mean batch loss."""
    model.train()
    batches = bucketed_batches(torch.randperm(len(ds), generator=gen), ds.humans_seen,
                               batch_size, gen)
    if max_batches:
        batches = batches[:max_batches]
    total = 0.0
    bar = tqdm(batches, desc=desc, disable=not progress, leave=False, file=sys.stderr)
    for i, idx in enumerate(bar):
        b = ds.batch(idx)
        params, _ = model(b.disp, b.rel)
        loss = training_loss(params, b, pos_weight, pos_loss)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        total += float(loss.detach())
        if i % 20 == 0:
            bar.set_postfix(loss=f"{total / (i + 1):.3f}")
    return total / max(len(batches), 1)


# --------------------------------------------------------------------------------------------
# run
# --------------------------------------------------------------------------------------------
def write_log(path: Path, history: list[dict[str, Any]]) -> None:
    """Rewrite the CSV log from the checkpoint's history (so it always matches the checkpoint)."""
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=LOG_FIELDS)
        w.writeheader()
        for row in history:
            w.writerow({k: row[k] for k in LOG_FIELDS})


def load_or_collect(cfg: GSTTrainConfig) -> dict[str, Any]:
    """The data file, collected first (``envs`` x ``steps``, ``seed``) if it does not exist."""
    path = Path(cfg.data)
    if not path.exists():
        print(f"{path} not found: collecting {cfg.envs} envs x {cfg.steps} steps", file=sys.stderr)
        save_data(collect(cfg.humans, cfg.envs, cfg.steps, cfg.seed, progress=cfg.progress), path)
    data = load_data(path)
    if data["meta"].get("humans") != cfg.humans:
        raise ValueError(f"{path} holds humans={data['meta'].get('humans')!r} trajectories, "
                         f"not {cfg.humans!r}")
    return data


def data_fingerprint(data: dict[str, Any]) -> list[float]:
    """Cheap identity of a data file's contents (a resumed run must see the same data)."""
    return [float(data["pos"].double().sum()), float(data["visible"].sum()),
            float(data["episode"].sum())]


def _command(cfg: GSTTrainConfig) -> str:
    """The command line that reproduces ``cfg`` (non-default, training-relevant keys)."""
    args = [f"{k}={v}" for k, v in asdict(cfg).items()
            if k == "humans" or (k not in ("progress", "stop_after")
                                 and v != getattr(GSTTrainConfig(), k))]
    return " ".join(["python -m crowdrl.predict.train_gst", *args])


def sidecar(cfg: GSTTrainConfig, ckpt: dict[str, Any], data_info: dict[str, Any],
            command: str = "") -> dict[str, Any]:
    """How the shipped weights were made (written next to them as JSON)."""
    hist = ckpt["history"]
    best = hist[ckpt["best_epoch"] - 1]
    return {
        "file": Path(cfg.out).name, "humans": cfg.humans, "format": "crowdrl.predict.gst.save_gst",
        "params": sum(v.numel() for v in ckpt["best_state"].values()),
        "model": asdict(GSTConfig()),
        "data": data_info,
        "training": {
            "epochs": cfg.epochs, "epochs_done": ckpt["epoch"], "batch_size": cfg.batch_size,
            "optimiser": "Adam", "lr": cfg.lr, "lr_step_epochs": max(1, cfg.epochs // 4),
            "gamma": cfg.gamma, "seed": cfg.seed, "future_targets": cfg.future,
            "goal_changes": cfg.goal_changes, "init": cfg.init or None,
            "pos_weight": cfg.pos_weight, "pos_loss": cfg.pos_loss,
            "selection": "best validation NLL + pos_weight x position error",
            "max_batches": cfg.max_batches, "threads": cfg.threads,
            "train_seconds": round(sum(r["seconds"] for r in hist), 1),
            "best_epoch": ckpt["best_epoch"],
        },
        "results": {
            "best_val_nll": best["val_nll"], "final_val_nll": hist[-1]["val_nll"],
            "final_train_loss": hist[-1]["train_loss"], "best_val_pos": best["val_pos"],
            "val_ade": best["val_ade"],
            "val_fde": best["val_fde"], "val_const_vel_ade": best["val_cv_ade"],
            "val_const_vel_fde": best["val_cv_fde"], "val_humans": best["val_humans"],
        },
        "reference_val_nll": REFERENCE_NLL,
        "torch": ckpt.get("torch", str(torch.__version__)),
        "commit": ckpt.get("commit") or git_commit(), "command": command or _command(cfg),
    }


def _data_info(cfg: GSTTrainConfig, meta: dict[str, Any], val_envs: Any, windows_train: int,
               windows_val: int) -> dict[str, Any]:
    """The sidecar's ``data`` entry: where the windows came from and how they were split."""
    return {
        "path": cfg.data, "envs": meta["envs"], "steps": meta["steps"], "seed": meta["seed"],
        "episodes": meta.get("episodes"), "policy": meta.get("policy"),
        "visible_fraction": meta.get("visible_fraction"),
        "collect_seconds": meta.get("seconds"), "collect_commit": meta.get("commit"),
        "val_envs": [int(val_envs[0]), int(val_envs[-1])],
        "windows_train": windows_train, "windows_val": windows_val,
    }


def _start_or_resume(ckpt_path: Path, cfg: GSTTrainConfig, data: dict[str, Any], model: Any,
                     opt: Any, sched: Any) -> dict[str, Any]:
    """A fresh training record, or the one at ``ckpt_path`` (same config and data, else
    ``ValueError``) with model, optimiser, scheduler and torch RNG restored from it."""
    if not ckpt_path.exists():
        return {"epoch": 0, "history": [], "best_epoch": 0, "best_state": None,
                "config": cfg.identity(), "commit": git_commit(),
                "torch": str(torch.__version__), "data": data_fingerprint(data)}
    ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=True)
    diff = {k: (ckpt["config"].get(k), v) for k, v in cfg.identity().items()
            if ckpt["config"].get(k) != v}
    if diff:
        raise ValueError(f"{ckpt_path} is a run with a different config (saved, requested): "
                         f"{diff}; use another run_dir= or delete it")
    if ckpt.get("data", data_fingerprint(data)) != data_fingerprint(data):
        raise ValueError(f"{ckpt_path} was trained on different data than {cfg.data}; use "
                         "another run_dir= or delete it")
    model.load_state_dict(ckpt["model"])
    opt.load_state_dict(ckpt["optimizer"])
    sched.load_state_dict(ckpt["scheduler"])
    torch.set_rng_state(ckpt["rng"])
    print(f"resuming {ckpt_path} after epoch {ckpt['epoch']}", file=sys.stderr)
    return ckpt


def train(cfg: GSTTrainConfig) -> dict[str, Any]:
    """Train (or resume) and export; returns the sidecar dict."""
    command = _command(cfg)
    cfg = cfg.resolved()
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    data = load_or_collect(cfg)
    train_envs, val_envs = split_envs(data["pos"].shape[0], cfg.val_frac)
    train_ds = WindowDataset(data, train_envs, future=cfg.future, goal_changes=cfg.goal_changes)
    val_ds = WindowDataset(data, val_envs, future=cfg.future, goal_changes=cfg.goal_changes)
    data_info = _data_info(cfg, data["meta"], val_envs, len(train_ds), len(val_ds))
    if len(train_ds) == 0 or len(val_ds) == 0:
        raise ValueError(f"{cfg.data}: no training or validation windows ({data_info})")

    torch.manual_seed(cfg.seed)
    model = GST(GSTConfig())
    init_meta = None
    if cfg.init:  # fine-tuning: start from saved weights (their provenance goes in the sidecar)
        model.load_state_dict(load_gst(cfg.init).state_dict())
        init_meta = read_gst_checkpoint(cfg.init).meta
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=max(1, cfg.epochs // 4),
                                            gamma=cfg.gamma)
    ckpt_path = run_dir / CHECKPOINT
    ckpt = _start_or_resume(ckpt_path, cfg, data, model, opt, sched)

    done_now = 0
    for epoch in range(ckpt["epoch"] + 1, cfg.epochs + 1):
        if cfg.stop_after and done_now >= cfg.stop_after:
            break
        t0 = time.perf_counter()
        lr = opt.param_groups[0]["lr"]
        gen = torch.Generator().manual_seed(cfg.seed * 100_003 + epoch)
        train_loss = train_epoch(model, opt, train_ds, cfg.batch_size, gen, cfg.max_batches,
                                 cfg.progress, desc=f"gst {cfg.humans} {epoch}/{cfg.epochs}",
                                 pos_weight=cfg.pos_weight, pos_loss=cfg.pos_loss)
        val = evaluate_windows(model, val_ds, pos_loss=cfg.pos_loss)
        sched.step()
        row = {"epoch": epoch, "train_loss": train_loss, "val_nll": val["nll"],
               "val_pos": val["pos"], "val_loss": val["nll"] + cfg.pos_weight * val["pos"],
               "val_ade": val["ade"], "val_fde": val["fde"], "lr": float(f"{lr:.6g}"),
               "seconds": round(time.perf_counter() - t0, 2), "val_cv_ade": val["cv_ade"],
               "val_cv_fde": val["cv_fde"], "val_humans": val["humans"]}
        ckpt["history"].append(row)
        if ckpt["best_state"] is None or row["val_loss"] < ckpt["history"][
                ckpt["best_epoch"] - 1]["val_loss"]:
            ckpt["best_epoch"] = epoch
            ckpt["best_state"] = {k: v.detach().clone() for k, v in model.state_dict().items()}
        ckpt.update(epoch=epoch, model=model.state_dict(), optimizer=opt.state_dict(),
                    scheduler=sched.state_dict(), rng=torch.get_rng_state())
        save_torch_atomic(ckpt, ckpt_path)
        write_log(run_dir / LOG, ckpt["history"])
        done_now += 1
        print(f"epoch {epoch}: train {train_loss:.3f} val nll {val['nll']:.3f} pos "
              f"{val['pos']:.5f} ade {val['ade']:.4f} "
              f"fde {val['fde']:.4f} (const vel {val['cv_ade']:.4f}/{val['cv_fde']:.4f}) "
              f"lr {lr:.2e} {row['seconds']:.0f}s", file=sys.stderr)

    if ckpt["epoch"] < cfg.epochs:
        print(f"stopped after epoch {ckpt['epoch']} of {cfg.epochs}; re-run to resume",
              file=sys.stderr)
        return {"epochs_done": ckpt["epoch"], "run_dir": str(run_dir)}
    best = GST(GSTConfig())
    best.load_state_dict(ckpt["best_state"])
    info = sidecar(cfg, ckpt, data_info, command)
    if init_meta is not None:
        info["init_from"] = init_meta
    save_gst(best, cfg.out, meta=info)
    Path(cfg.out).with_suffix(".json").write_text(json.dumps(info, indent=2) + "\n")
    print(f"wrote {cfg.out} (best epoch {ckpt['best_epoch']}, val NLL "
          f"{info['results']['best_val_nll']:.3f})", file=sys.stderr)
    return info


def main(argv: list[str] | None = None) -> dict[str, Any]:
    cfg = parse_args(sys.argv[1:] if argv is None else argv)
    torch.set_num_threads(max(1, cfg.threads))
    return train(cfg)


if __name__ == "__main__":
    main()
