"""Per-step outcome codes (the reference's info classes), shared by simulator and rewards."""

from enum import IntEnum


class Outcome(IntEnum):
    """``("info", "outcome")`` values. The simulator decides TIMEOUT > COLLISION >
    COLLISION_OBSTACLE > GOAL; the reward decides DANGER (it owns the danger-zone definition).

    ``COLLISION`` is a collision with a human (the paper's CR counts these);
    ``COLLISION_OBSTACLE`` the robot touching a static obstacle (only in scenes with obstacles;
    its own code so that CR keeps the paper's meaning and ``CR_obstacle`` is counted apart).
    """

    NOTHING = 0
    DANGER = 1
    GOAL = 2
    COLLISION = 3
    TIMEOUT = 4
    COLLISION_OBSTACLE = 5


TERMINAL = (Outcome.GOAL, Outcome.COLLISION, Outcome.TIMEOUT, Outcome.COLLISION_OBSTACLE)
"""The outcomes that end an episode."""


def is_collision(outcome):
    """Where an outcome code (tensor) is a collision of either kind (human or obstacle)."""
    return (outcome == Outcome.COLLISION) | (outcome == Outcome.COLLISION_OBSTACLE)
