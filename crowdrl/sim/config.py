"""Simulator configuration: every scenario and physics parameter in one dataclass.

Defaults are those of the reference (CrowdNav++ / TGRF, see ``docs/simulator.md``). Quirks of the
reference are explicit fields; the docstring of each says which value reproduces it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

KINEMATICS = ("holonomic", "unicycle")
STEP_ORDERS = ("reference", "post_move")
TIMEOUTS = ("reference", "exact")
START_NOISES = ("reference", "centered")
ARRIVALS = ("auto", "respawn", "new_goal")
DEFAULT_SPAWN_CLEARANCE = 0.25  # CN++'s discomfort_dist: a "from the reward" clearance w/o reward


@dataclass
class SimConfig:
    """All parameters of the crowd simulator (reference defaults)."""

    # scenario
    scenario: str = "circle_crossing"  # a registered one (crowdrl.sim.scenario.SCENARIOS)
    num_humans: int = 20
    arena_size: float = 6.0  # robot start/goal uniform in [-a, a]^2
    circle_radius: float = 6.0 * math.sqrt(2.0)  # circle crossing: humans start on this circle
    square_width: float = 10.0  # square crossing (CrowdNav)
    robot_goal_min_dist: float = 8.0  # holonomic start-goal distance (reference var_num)
    unicycle_goal_min_dist: float = 4.0  # unicycle: start on the arena circle, goal >= 4 m away
    # discomfort_dist added to r_i + r_j in spawn / goal-change checks; < 0: the reward's d_disc
    # (CrowdNavEnv fills it in, as the reference reads reward.discomfort_dist), else 0.25
    spawn_clearance: float = -1.0
    start_noise: str = "reference"  # "reference": U(0, 2) per axis (biased, as CN++); "centered"
    random_goal_changing: bool = True
    goal_change_interval: float = 5.0
    goal_change_chance: float = 0.5
    arrival: str = "auto"  # "respawn" (CN++ holonomic), "new_goal" (unicycle, DS-RNN); auto
    # agents
    robot_radius: float = 0.3
    robot_v_pref: float = 1.0
    human_radius: float = 0.3
    human_v_pref: float = 1.0
    randomize_attributes: bool = True
    human_radius_range: tuple[float, float] = (0.3, 0.5)
    human_v_pref_range: tuple[float, float] = (0.5, 1.5)
    robot_visible: bool = False  # humans ignore the robot (reference default)
    # sensing
    sensor_range: float = 5.0  # surface to surface (reference)
    fov: float = 2.0 * math.pi
    occlusion: bool = False  # humans behind a static obstacle are not detected (line of sight)
    lidar_rays: int = 0  # > 0: a "lidar" observation [B, lidar_rays] (0: no lidar key)
    lidar_range: float = 5.0  # m, from the robot centre; the lidar reads hit distance / range
    lidar_humans: bool = False  # the lidar's rays also hit human discs (else obstacles only)
    # time
    dt: float = 0.25
    time_limit: float = 50.0
    timeout: str = "reference"  # "reference": t >= time_limit - 1 on the pre-move clock (49 s)
    step_order: str = "reference"  # "reference": reward/termination on the pre-move state
    # humans
    human_model: str = "orca"
    orca_neighbor_dist: float = -1.0  # < 0: U(5, 10) per episode (the reference's side effect)
    orca_neighbor_dist_range: tuple[float, float] = (5.0, 10.0)
    orca_max_neighbors: int = -1  # < 0: all other agents
    orca_time_horizon: float = 5.0
    orca_safety_space: float = 0.15  # RVO radius = r + 0.01 + safety_space
    sf_A: float = 2.0
    sf_B: float = 1.0
    sf_KI: float = 1.0
    # robot
    kinematics: str = "holonomic"
    unicycle_dv_range: tuple[float, float] = (-0.1, 0.087)
    unicycle_dtheta_max: float = 0.06
    goal_radius: float = -1.0  # < 0: robot radius (holonomic) or 0.6 (unicycle)
    # observation
    invisible_value: float = 15.0  # undetected humans' spatial edges
    sort_humans: bool = True

    def __post_init__(self) -> None:
        # Hydra/OmegaConf hand lists; keep tuples for ranges.
        for f in ("human_radius_range", "human_v_pref_range", "orca_neighbor_dist_range",
                  "unicycle_dv_range"):
            v = getattr(self, f)
            if not isinstance(v, tuple):
                object.__setattr__(self, f, tuple(v))

    @property
    def arrival_mode(self) -> str:
        if self.arrival != "auto":
            return self.arrival
        return "respawn" if self.kinematics == "holonomic" else "new_goal"

    @property
    def effective_goal_radius(self) -> float:
        if self.goal_radius >= 0:
            return self.goal_radius
        return self.robot_radius if self.kinematics == "holonomic" else 0.6

    @property
    def effective_spawn_clearance(self) -> float:
        """The clearance the spawn / goal-change checks use (``DEFAULT_SPAWN_CLEARANCE`` while it
        is still "from the reward", i.e. for a simulator used without a reward)."""
        return self.spawn_clearance if self.spawn_clearance >= 0 else DEFAULT_SPAWN_CLEARANCE

    def with_reward_clearance(self, d_disc: float) -> SimConfig:
        """This config with a "from the reward" (< 0) ``spawn_clearance`` set to the reward's
        ``d_disc``; an explicit clearance is kept."""
        return self if self.spawn_clearance >= 0 else replace(self, spawn_clearance=float(d_disc))

    @property
    def goal_change_every(self) -> int:
        """Goal changes happen every this many steps (reference: ``global_time % 5 == 0``)."""
        return max(1, round(self.goal_change_interval / self.dt))

    def validate(self) -> SimConfig:
        """Raise ``ValueError`` naming the first invalid field."""
        from crowdrl.sim.humans import HUMAN_MODELS
        from crowdrl.sim.scenario import scenario_names

        choices = {
            "scenario": scenario_names(), "human_model": tuple(HUMAN_MODELS),
            "kinematics": KINEMATICS,
            "step_order": STEP_ORDERS, "timeout": TIMEOUTS, "start_noise": START_NOISES,
            "arrival": ARRIVALS,
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r} is not one of {allowed}")
        if int(self.num_humans) < 1:
            raise ValueError(f"num_humans must be >= 1, got {self.num_humans}")
        if int(self.lidar_rays) != self.lidar_rays or self.lidar_rays < 0:
            raise ValueError(f"lidar_rays must be an integer >= 0, got {self.lidar_rays}")
        positive = ("arena_size", "circle_radius", "square_width", "robot_radius", "robot_v_pref",
                    "human_radius", "human_v_pref", "dt", "time_limit", "orca_time_horizon",
                    "fov", "goal_change_interval", "lidar_range")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        nonneg = ("sensor_range", "robot_goal_min_dist", "orca_safety_space",
                  "unicycle_goal_min_dist", "unicycle_dtheta_max")
        for name in nonneg:
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("human_radius_range", "human_v_pref_range", "orca_neighbor_dist_range"):
            lo, hi = getattr(self, name)
            if not (0 < lo <= hi):
                raise ValueError(f"{name} must satisfy 0 < low <= high, got {(lo, hi)}")
        if not 0.0 <= self.goal_change_chance <= 1.0:
            raise ValueError(f"goal_change_chance must be in [0, 1], got {self.goal_change_chance}")
        if self.robot_goal_min_dist >= 2 * math.sqrt(2) * self.arena_size:
            raise ValueError("robot_goal_min_dist is larger than the arena diagonal")
        if self.time_limit <= (1.0 if self.timeout == "reference" else 0.0):
            raise ValueError(f"time_limit={self.time_limit} leaves no step before the timeout")
        return self

    def replace(self, **overrides: Any) -> SimConfig:
        """A copy with ``overrides``; unknown names raise ``ValueError``."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(f"unknown simulator option(s) {unknown}; valid: {sorted(known)}")
        return replace(self, **overrides)
