"""Bit-identity dump for refactors: rollouts and a smoke training run, as hashes in one JSON.

Records (a) a 40-step rollout of ``CrowdNavEnv`` under a fixed random policy for ORCA / social
force humans x the none / const vel / truth / GST predictors (and a few spec variants: another
reward, a method option, an env override), every tensor of every step hashed; (b) 3 PPO updates
of ``crowdrl.train.train`` at a tiny preset for three methods: the logged losses, a hash of the
final parameters and ``progress.csv`` / ``curve.csv`` without their timing columns; (c) a few
``python -m crowdrl.run`` configs composed and resolved: the ``config.yaml`` record, the spec a
checkpoint saves, the training config and a rollout of the run's env. Only public entry points
are used (``crowdrl.train.train``, ``preset``, ``crowdrl.config.resolve``,
``crowdrl.experiment.RunSpec`` / ``make_env``), so the same script runs on the code before and
after a change:

    PYTHONPATH=<tree> python benchmarks/ab_dump.py --out /tmp/before.json
    PYTHONPATH=<tree> python benchmarks/ab_dump.py --out /tmp/after.json --compare /tmp/before.json
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import sys
import tempfile
from pathlib import Path

import torch

TIMING_COLUMNS = {"env_steps_per_s", "rollout_s", "sim_s", "predict_s", "update_s",
                  "update_forward_s", "update_backward_s", "wall_s"}
ROLLOUT_STEPS = 40


def tensor_hash(t: torch.Tensor, h: hashlib._Hash) -> None:
    """Feed a tensor's dtype, shape and bytes into ``h``."""
    t = t.detach().cpu().contiguous()
    h.update(f"{t.dtype}{tuple(t.shape)}".encode())
    h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")


def td_hash(td, h: hashlib._Hash) -> None:
    """Every leaf of a TensorDict, in sorted key order."""
    for key in sorted(td.keys(include_nested=True, leaves_only=True), key=str):
        h.update(str(key).encode())
        tensor_hash(td.get(key), h)


def rollout_dump(spec_kwargs: dict, num_envs: int = 4) -> str:
    """Hash of a ``ROLLOUT_STEPS``-step rollout with uniform random actions in [-1, 1]."""
    from crowdrl.experiment import RunSpec, make_env

    env = make_env(RunSpec(**spec_kwargs), num_envs)
    env.set_seed(spec_kwargs.get("seed", 0))
    gen = torch.Generator().manual_seed(1234)
    h = hashlib.sha256()
    td = env.reset()
    td_hash(td, h)
    for _ in range(ROLLOUT_STEPS):
        td.set("action", torch.rand(num_envs, 2, generator=gen) * 2 - 1)
        stepped, td = env.step_and_maybe_reset(td)
        td_hash(stepped, h)
    return h.hexdigest()


def read_csv(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with path.open() as f:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS}
                for row in csv.DictReader(f)]


def train_dump(method: str) -> dict:
    """Losses, final-parameter hash and CSVs of 3 smoke PPO updates."""
    from crowdrl.experiment import RunSpec
    from crowdrl.train import preset, train

    cfg = preset("smoke", total_env_steps=8 * 10 * 3, eval_every=2, eval_cases=4, eval_batch=4)
    with tempfile.TemporaryDirectory() as d:
        res = train(RunSpec(method=method, seed=3), cfg, Path(d) / "run", commit="ab")
        h = hashlib.sha256()
        for k, v in sorted(res.model.state_dict().items()):
            h.update(k.encode())
            tensor_hash(v, h)
        progress = read_csv(Path(d) / "run" / "progress.csv")
        curve = read_csv(Path(d) / "run" / "curve.csv")
        ckpt = torch.load(Path(d) / "run" / "checkpoints" / "last.pt", weights_only=False)
    return {"updates": res.updates, "frames": res.frames, "episodes": res.episodes,
            "params_sha256": h.hexdigest(), "progress": progress, "curve": curve,
            "checkpoint_config": json.loads(json.dumps(ckpt["config"], default=str))}


def hydra_dump(overrides: list[str]) -> dict:
    """A composed and resolved ``python -m crowdrl.run`` config: its record (config.yaml), the
    spec's identity (a checkpoint's ``spec``), the train config and a rollout of its env."""
    from hydra import compose, initialize_config_dir

    from crowdrl.config import register_configs, resolve

    conf = Path(__file__).resolve().parents[1] / "conf"
    register_configs()
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[*overrides, "results_dir=/tmp/ab"])
    run = resolve(cfg)
    from crowdrl.experiment import make_env

    env = make_env(run.spec, 3)
    env.set_seed(run.spec.seed)
    gen = torch.Generator().manual_seed(99)
    h = hashlib.sha256()
    td = env.reset()
    for _ in range(ROLLOUT_STEPS // 2):
        td.set("action", torch.rand(3, 2, generator=gen) * 2 - 1)
        stepped, td = env.step_and_maybe_reset(td)
        td_hash(stepped, h)
    from dataclasses import asdict

    return {"record": json.loads(json.dumps(run.record, default=str)),
            "identity": json.loads(json.dumps(run.spec.identity(), default=str)),
            "train": asdict(run.train), "run_dir": str(run.run_dir), "rollout": h.hexdigest()}


HYDRA = {
    "default": [],
    "gst-liu-sf": ["method=gst", "reward=liu", "humans.model=sf", "train=cpu", "seed=2"],
    "dsrnn-unicycle": ["method=dsrnn", "env=unicycle", "train=smoke"],
    "constvel-latest": ["method=constvel", "method.velocity=latest", "env.num_humans=7"],
    "gst-sfweights": ["method=gst", "method.gst_weights=sf", "reward=tgrf",
                      "reward.r_pred_timing=pre_move"],
    "lidar-obstacles-grid": ["method=constvel_lidar", "env.scenario=circular_crossing_obstacles",
                             "env.lidar_rays=16", "env.occlusion=true",
                             'eval.grid=["humans=orca,sf"]'],
}

ROLLOUTS = {
    f"{humans}-{method}": {"method": method, "humans": humans}
    for humans in ("orca", "sf") for method in ("nopred", "constvel", "truth", "gst")
}
ROLLOUTS.update({
    "orca-constvel-liu": {"method": "constvel", "reward": "liu"},
    "orca-constvel-latest": {"method": "constvel", "method_options": {"velocity": "latest"}},
    "orca-gst-sfweights": {"method": "gst", "method_options": {"gst_weights": "sf"}},
    "orca-dsrnn-n6-unicycle": {"method": "dsrnn", "kinematics": "unicycle",
                               "env_overrides": {"num_humans": 6}},
    # static obstacles: ORCA / social force humans avoiding them, occlusion and the lidar
    "orca-constvel_lidar-obstacles": {"method": "constvel_lidar", "env_overrides": {
        "scenario": "circular_crossing_obstacles", "lidar_rays": 16, "occlusion": True}},
    "sf-nopred-corridor": {"method": "nopred", "humans": "sf",
                           "env_overrides": {"scenario": "corridor"}},
    "orca-truth-doorway": {"method": "truth", "env_overrides": {"scenario": "doorway",
                                                                "lidar_rays": 8}},
})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--compare", type=Path, default=None, help="an earlier dump: exit 1 if != ")
    args = ap.parse_args()
    torch.set_num_threads(1)
    doc = {"rollouts": {k: rollout_dump(v) for k, v in ROLLOUTS.items()},
           "hydra": {k: hydra_dump(v) for k, v in HYDRA.items()},
           "train": {m: train_dump(m) for m in ("constvel", "gst", "dsrnn")}}
    args.out.write_text(json.dumps(doc, indent=1, sort_keys=True))
    if args.compare is None:
        return
    ref = json.loads(args.compare.read_text())
    bad = [k for k in ref["rollouts"] if ref["rollouts"][k] != doc["rollouts"].get(k)]
    for k, r in ref.get("hydra", {}).items():
        bad += [f"hydra.{k}.{f}" for f, v in r.items() if doc["hydra"].get(k, {}).get(f) != v]
    for m, r in ref["train"].items():
        for field, value in r.items():
            if doc["train"][m].get(field) != value:
                bad.append(f"train.{m}.{field}")
    print(json.dumps({"identical": not bad, "differs": bad}))
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
