"""The batched crowd simulator: configuration, human models, scenarios, sensing, step functions.

Importing the package registers the named scenarios of `crowdrl.sim.scenarios` beside the
built-in ones of `crowdrl.sim.scenario` (their registry), so a scenario lookup finds them all.
"""

import crowdrl.sim.scenarios  # noqa: F401  (each module registers its scenario)
