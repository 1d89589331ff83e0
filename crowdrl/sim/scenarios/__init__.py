"""The field's named scenarios (Francis et al. 2023; the names of social-jym), one file each.

Importing this package registers them in :data:`crowdrl.sim.scenario.SCENARIOS` beside the
built-in ``circle_crossing`` and ``square_crossing``. They are torch-only (the native scenario
backend serves the built-in two); each draws from the per-env RNG with slot numbers of its own.
Three have static obstacles (a ``Scenario.obstacles`` hook): ``corridor``, ``doorway`` and
``circular_crossing_obstacles``.
"""

from crowdrl.sim.scenarios import (  # noqa: F401  (each registers its scenario)
    circular_crossing_obstacles,
    corridor,
    crowd_navigation,
    delayed_circular_crossing,
    doorway,
    parallel_traffic,
    perpendicular_traffic,
    robot_crowding,
)
