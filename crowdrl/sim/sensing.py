"""What the robot perceives: visibility and the reference observation layout."""

from __future__ import annotations

import torch

from crowdrl.sim.config import SimConfig
from crowdrl.sim.geometry import visible


def robot_heading(state: dict[str, torch.Tensor], cfg: SimConfig) -> torch.Tensor:
    """Heading used by the FOV test: velocity direction (holonomic) or theta (unicycle)."""
    if cfg.kinematics == "holonomic":
        v = state["robot_vel"]
        return torch.atan2(v[:, 1], v[:, 0])
    return state["robot_theta"]


def visibility(state: dict[str, torch.Tensor], cfg: SimConfig) -> torch.Tensor:
    """``[B, N]`` bool: the human is inside the robot's FOV and sensor range and, with
    ``cfg.occlusion`` in a scene with static obstacles, no obstacle edge crosses the segment
    from the robot's centre to the human's (`crowdrl.sim.lidar.line_of_sight`)."""
    vis = visible(state["robot_pos"], robot_heading(state, cfg), cfg.robot_radius,
                  state["human_pos"], state["human_radius"], sensor_range=cfg.sensor_range,
                  fov=cfg.fov)
    if cfg.occlusion and "obstacles" in state:
        from crowdrl.sim.lidar import line_of_sight

        vis = vis & line_of_sight(state["robot_pos"], state["human_pos"], state["obstacles"],
                                  state["obstacle_vertices"])
    return vis


def lidar(state: dict[str, torch.Tensor], cfg: SimConfig) -> torch.Tensor:
    """The ``"lidar"`` observation ``[B, cfg.lidar_rays]``: each ray's hit distance from the
    robot's centre divided by ``lidar_range``, clipped to ``[0, 1]`` (1: nothing within range;
    0: the centre is inside an obstacle). Ray ``i`` points at ``robot_heading + 2 pi i / R``
    (`crowdrl.sim.lidar.ray_angles`), so the scan turns with a unicycle robot; the rays hit the
    static obstacles and, with ``lidar_humans``, the human discs."""
    from crowdrl.sim.lidar import lidar_scan

    humans = {}
    if cfg.lidar_humans:
        humans = {"human_pos": state["human_pos"], "human_radius": state["human_radius"]}
    ranges = lidar_scan(state["robot_pos"], state.get("obstacles"),
                        state.get("obstacle_vertices"), num_rays=cfg.lidar_rays,
                        max_range=cfg.lidar_range, heading=robot_heading(state, cfg), **humans)
    return (ranges / cfg.lidar_range).clamp(0.0, 1.0)


def spatial_edges(
    robot_pos: torch.Tensor, human_pos: torch.Tensor, vis: torch.Tensor, cfg: SimConfig,
    pred_pos: torch.Tensor | None = None, pred_mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Reference spatial edges ``[B, N, 2 (K + 1)]``, sorted by current distance.

    Columns: the current position relative to the robot, then (with predictions) the K predicted
    positions relative to the *current* robot position. Visible humans without a valid prediction
    repeat their current relative position (the GST wrapper's placeholder); undetected humans are
    ``invisible_value`` (15) everywhere, so they sort last.
    """
    rel = human_pos - robot_pos[:, None]
    cols = [rel]
    if pred_pos is not None:
        k = pred_pos.shape[2]
        pr = pred_pos - robot_pos[:, None, None]
        ok = pred_mask if pred_mask is not None else vis
        pr = torch.where(ok[:, :, None, None], pr, rel[:, :, None].expand(-1, -1, k, -1))
        cols.append(pr.flatten(2))
    edges = torch.cat(cols, -1)
    edges = torch.where(vis[..., None], edges, torch.full_like(edges, cfg.invisible_value))
    if cfg.sort_humans:
        order = torch.argsort(torch.linalg.vector_norm(edges[..., :2], dim=-1), dim=-1,
                              stable=True)
        edges = torch.gather(edges, 1, order[..., None].expand_as(edges))
    return edges


def robot_node(state: dict[str, torch.Tensor], cfg: SimConfig) -> torch.Tensor:
    """``[B, 7]`` = ``[px, py, r, gx, gy, v_pref, theta]`` in world coordinates (reference)."""
    p, g = state["robot_pos"], state["robot_goal"]
    r = torch.full_like(p[:, :1], cfg.robot_radius)
    vp = torch.full_like(p[:, :1], cfg.robot_v_pref)
    return torch.cat((p, r, g, vp, state["robot_theta"][:, None]), -1)
