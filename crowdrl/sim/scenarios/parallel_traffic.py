"""Parallel traffic: the robot walks against a stream of humans along a 3 m wide band.

Geometry (social-jym's numbers, ``L = 14``, ``H = 3``): the robot starts at ``(-L/2 + 1, 0)`` =
``(-6, 0)`` and goes to ``(L/2 - 1, 0)`` = ``(6, 0)``. The humans start uniformly in the band
``|y| <= 1.5``, ``x ∈ [-4, -4 + W]``, ``W = max(13, crowd_area / 3)`` (the band grows with the
crowd so that 40 humans still fit clear of each other), and walk straight left to
``(-10, y0)``, against the robot. A human that reaches its goal re-enters at the start side
behind everyone (:func:`~crowdrl.sim.scenarios.common.requeue`, no draws). No random goal
changes. Torch only (the native scenario backend serves the built-in scenarios); draws: slots
110_000 + round.
"""

from crowdrl.sim.scenario import register_scenario
from crowdrl.sim.scenarios.common import TRAFFIC_LENGTH as L
from crowdrl.sim.scenarios.common import traffic

register_scenario(traffic("parallel_traffic", robot_start=(-L / 2 + 1, 0.0),
                          robot_goal=(L / 2 - 1, 0.0), x0=-L / 2 + 3, min_width=L - 1,
                          slot=110_000))
