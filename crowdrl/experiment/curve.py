"""The learning curve: the trainer's default evaluation hook (``curve.csv``'s rows)."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

from crowdrl.evaluate import evaluate
from crowdrl.experiment.build import make_env
from crowdrl.experiment.spec import RunSpec


def learning_curve_point(spec: RunSpec, cfg: Any, ac, update: int, frames: int,
                         episodes: int) -> dict[str, Any]:
    """The current policy (mean actions) on ``cfg.eval_cases`` test cases from
    ``cfg.eval_case_offset`` on (``cfg``: a `crowdrl.train_config.TrainConfig`); the torch RNG
    and the module's mode are left as they were."""

    def policy(td: TensorDictBase) -> TensorDictBase:
        with torch.no_grad():
            return ac.act(td, deterministic=True)

    was_training = ac.training
    ac.eval()
    rng = torch.get_rng_state()
    res = evaluate(policy, lambda n: make_env(spec, n, phase="test",
                                              compute_intrusion=cfg.eval_intrusion),
                   num_cases=cfg.eval_cases, batch_size=min(cfg.eval_batch, cfg.eval_cases),
                   case_offset=cfg.eval_case_offset, device=spec.device, progress=False)
    torch.set_rng_state(rng)
    ac.train(was_training)
    s = res.summary
    return {"update": update, "frames": frames, "episodes": episodes,
            **{k: s[k] for k in ("SR", "CR", "TR", "NT", "PL", "ITR", "SD")
               if k in s and (cfg.eval_intrusion or k not in ("ITR", "SD"))}}
