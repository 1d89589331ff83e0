"""Perpendicular traffic: the robot crosses a 3 m wide stream of humans at a right angle.

Geometry (social-jym's numbers, ``L = 14``, ``H = 3``): the robot starts at ``(0, L/2)`` =
``(0, 7)`` and goes to ``(0, -7)``. The humans start uniformly in the band ``|y| <= 1.5``,
``x ∈ [-6, -6 + W]``, ``W = max(14, crowd_area / 3)`` (the band grows with the crowd), and walk
straight left to ``(-10, y0)``, across the robot's path. A human that reaches its goal re-enters
at the start side behind everyone (:func:`~crowdrl.sim.scenarios.common.requeue`, no draws).
No random goal changes. Torch only (the native scenario backend serves the built-in
scenarios); draws: slots 120_000 + round.
"""

from crowdrl.sim.scenario import register_scenario
from crowdrl.sim.scenarios.common import TRAFFIC_LENGTH as L
from crowdrl.sim.scenarios.common import traffic

register_scenario(traffic("perpendicular_traffic", robot_start=(0.0, L / 2),
                          robot_goal=(0.0, -L / 2), x0=-L / 2 + 1, min_width=L, slot=120_000))
