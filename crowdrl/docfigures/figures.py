"""Regenerate the reward figures of docs/rewards.md (TGRF paper Figs. 3-6 + a reward-balance plot).

    python -m crowdrl.docfigures.figures [--out docs/figures]

Every curve is computed with `crowdrl.rewards` itself (`tgrf`, `normal_pdf`, `RewardFunction`), so
the figures show what the code does.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib
import numpy as np
import torch

from crowdrl.docfigures import save
from crowdrl.rewards import PRESETS, Outcome, RewardFunction, normal_pdf, pred_penalties, tgrf

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after selecting the Agg backend)

DPI = 90
COLORS = {"tgrf": "C0", "liu": "C1", "scan": "C2", "camrl": "C3", "dsrnn": "C4", "liu_fork": "C5"}


def _grid(extent: float, n: int = 61) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
    """Cartesian grid over [-extent, extent]^2 and the distance to the origin."""
    x = np.linspace(-extent, extent, n)
    xx, yy = np.meshgrid(x, x)
    return xx, yy, torch.from_numpy(np.hypot(xx, yy))


def _polar_grid(radius: float, n_r: int = 30, n_t: int = 61):
    """Polar grid of a disc plus a rim just outside it (so column-like shapes get their wall)."""
    radii = np.append(np.linspace(0, radius, n_r), radius * 1.001)
    r, t = np.meshgrid(radii, np.linspace(0, 2 * math.pi, n_t))
    return r * np.cos(t), r * np.sin(t), torch.from_numpy(r)


def _surface(ax, xx, yy, zz, title: str, cmap: str = "viridis", vmin=None, vmax=None) -> None:
    ax.plot_surface(
        xx,
        yy,
        zz,
        cmap=cmap,
        vmin=vmin,
        vmax=vmax,
        linewidth=0,
        antialiased=False,
        rcount=60,
        ccount=60,
    )
    ax.set(xlabel="X (m)", ylabel="Y (m)", title=title)


def fig3_normal(out: Path) -> Path:
    """Fig. 3: normal densities, (a) mu 0 sigma 1, (b) mu 0 sigma 2."""
    x = torch.linspace(-8, 8, 401, dtype=torch.float64)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    for ax, sigma, tag in zip(axes, (1.0, 2.0), "ab", strict=True):
        ax.plot(x, normal_pdf(x, 0.0, sigma))
        ax.set(title=f"({tag}) N(x; mu=0, sigma={sigma:g})", xlabel="x", ylabel="N(x; mu, sigma)")
        ax.grid(alpha=0.3)
    return _save(fig, out / "fig3_normal.png")


def fig4_tgrf_surface(out: Path) -> Path:
    """Fig. 4: TGRF(w 1, mu 0, sigma 2; x = dist(X, Y)) over the plane."""
    xx, yy, dist = _grid(6.0)
    fig = plt.figure(figsize=(6, 4.6))
    ax = fig.add_subplot(projection="3d")
    _surface(ax, xx, yy, tgrf(dist, 1.0, 0.0, 2.0).numpy(), "TGRF(w=1, mu=0, sigma=2; dist(X,Y))")
    ax.set_zlabel("TGRF")
    return _save(fig, out / "fig4_tgrf_surface.png")


def fig5_transformability(out: Path) -> Path:
    """Fig. 5: the same TGRF with sigma 5 (Gaussian) and 5000 (column) on a disc of radius 8 m."""
    radius = 8.0
    xx, yy, dist = _polar_grid(radius)
    fig = plt.figure(figsize=(10, 4.4))
    for i, (sigma, tag) in enumerate(((5.0, "a"), (5000.0, "b"))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        z = torch.where(dist <= radius, tgrf(dist, 1.0, 0.0, sigma), 0.0).numpy()
        _surface(ax, xx, yy, z, f"({tag}) w=1, mu=0, sigma={sigma:g}", vmin=0.0, vmax=1.0)
        ax.set_zlim(0, 1.05)
    return _save(fig, out / "fig5_transformability.png")


def fig6_reward_plane(
    out: Path, *, r_col: float = -10.0, contact: float = 0.6, d_disc: float = 5.0
) -> Path:
    """Fig. 6: negative reward over the plane: the r_col cylinder (centre distance < ``contact``),
    r_disc = -TGRF(w, 0, sigma; dist) inside ``d_disc``, 0 beyond; (a) w 8 sigma 3, (b) w 10
    sigma 1000."""
    xx, yy, dist = _polar_grid(d_disc + 2.0, n_r=60)
    fig = plt.figure(figsize=(10, 4.4))
    for i, (w, sigma, tag) in enumerate(((8.0, 3.0, "a"), (10.0, 1000.0, "b"))):
        z = torch.where(dist < d_disc, -tgrf(dist, w, 0.0, sigma), torch.zeros_like(dist))
        z = torch.where(dist < contact, torch.full_like(dist, r_col), z)
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        title = f"({tag}) w={w:g}, sigma={sigma:g}"
        _surface(ax, xx, yy, z.numpy(), title, cmap="viridis_r", vmin=r_col, vmax=0.0)
        ax.set_zlabel("reward")
    fig.suptitle(f"r_col = {r_col:g} inside {contact} m, r_disc inside d_disc = {d_disc:g} m")
    return _save(fig, out / "fig6_reward_plane.png")


def _r_disc_curve(name: str, d: torch.Tensor, human_speed: float = 0.0) -> torch.Tensor:
    """r_disc of preset ``name`` against surface distance ``d``, through `RewardFunction`
    (one human on the +x axis; ``human_speed`` > 0 walks it straight at the robot)."""
    fn = RewardFunction(PRESETS[name], has_predictions=False, kinematics="holonomic", dt=0.25)
    b = d.shape[0]
    human_pos = torch.stack([d + 0.6, torch.zeros_like(d)], -1)[:, None]
    human_vel = torch.tensor([-human_speed, 0.0], dtype=d.dtype).expand(b, 1, 2)
    out = fn(
        outcome=torch.full((b,), int(Outcome.NOTHING)),
        d_min=d,
        goal_dist=torch.ones_like(d),
        potential=torch.ones_like(d),
        robot_pos=torch.zeros(b, 2, dtype=d.dtype),
        human_pos=human_pos,
        human_vel=human_vel,
        human_radius=torch.full((b, 1), 0.3, dtype=d.dtype),
    )
    return out.terms["r_disc"]


def reward_balance(out: Path) -> Path:
    """r_disc against d_min with the r_pred(k=1) levels, and the r_pred staircase, per preset."""
    d = torch.linspace(0.0, 0.8, 401, dtype=torch.float64)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    with_pred = [name for name, cfg in PRESETS.items() if cfg.use_pred]
    width = 0.8 / len(with_pred)
    for name, cfg in PRESETS.items():
        c = COLORS.get(name)
        label = name + (" (reconstruction)" if cfg.is_reconstruction else "")
        disc = _r_disc_curve(name, d)
        ax1.plot(d, disc, color=c, label=f"{label}: r_disc")
        if name == "camrl":
            walking = _r_disc_curve(name, d, 1.0)
            ax1.plot(d, walking, color=c, ls="--", label="camrl, human walking at 1 m/s")
        if not cfg.use_pred:
            continue
        stairs = pred_penalties(5, cfg.r_col, cfg.pred_exponent_offset, d)
        ratio = float(stairs[0] / disc.min())
        ax1.axhline(float(stairs[0]), color=c, ls=":", label=f"{name}: r_pred(k=1) = {ratio:.0f}x")
        k = np.arange(1, 6) + (with_pred.index(name) - (len(with_pred) - 1) / 2) * width
        ax2.bar(k, stairs.numpy(), width=width, color=c, label=label)
    ax1.set(xlabel="d_min: surface distance to the closest human (m)", ylabel="reward")
    ax1.set_title("r_disc vs r_pred(k=1) (x: multiple of r_disc at contact)", fontsize=10)
    ax2.set(xlabel="predicted step k of the hit", ylabel="r_pred", xticks=range(1, 6))
    ax2.set_title("r_pred = r_col / 2^(k+1) (dsrnn: no r_pred)", fontsize=10)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return _save(fig, out / "reward_balance.png")


def _save(fig, path: Path) -> Path:
    return save(fig, path, DPI)


FIGURES = (fig3_normal, fig4_tgrf_surface, fig5_transformability, fig6_reward_plane, reward_balance)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/figures"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for make in FIGURES:
        path = make(args.out)
        print(f"{path} ({path.stat().st_size / 1024:.0f} KB)")


if __name__ == "__main__":
    main()
