"""The experiment layer, the composition root: what a run is and how it is built and run.

* `spec`: `RunSpec` (a run's identity) and the objects it resolves to; the one table of the
  config fields free between a run and its resumption or added after runs were saved.
* `build`: the factories of a run's environment and actor-critic (`make_env`,
  `make_actor_critic`), sized from the spec alone.
* `curve`: the learning-curve evaluation the trainer calls.
* `execute`: a run folder from start to ``COMPLETE``: lock, train, evaluate in memory, the
  checkpoint series, the rendered episode (``python -m crowdrl.run`` calls it; imported on its
  own, since it stands above the trainer and the inference API that use the modules here).
* `report`: the report with the paper's method names (``crowdrl-report``; imported on its own:
  `crowdrl.report` knows nothing of methods, this hands it their naming).

Every floor below (simulator, env, rewards, predictors, policies, PPO, evaluation) knows
nothing of runs.
"""

from crowdrl.experiment.build import (
    env_kwargs,
    make_actor_critic,
    make_env,
    observation_layout,
    with_recurrent_state,
)
from crowdrl.experiment.curve import learning_curve_point
from crowdrl.experiment.spec import ResolvedSpec, RunSpec, import_plugins

__all__ = ["ResolvedSpec", "RunSpec", "env_kwargs", "import_plugins", "learning_curve_point",
           "make_actor_critic", "make_env", "observation_layout", "with_recurrent_state"]
