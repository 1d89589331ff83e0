"""Make ``tests/data/orca_rvo2_obstacle_collisions.npz``: RVO2 on agents that touch, overlap or
sit inside obstacles (the collision branches of RVO2's obstacle lines, which the shared fixture,
whose agents all start clear, never takes).

Usage: ``python make_obstacle_collisions.py RVO2_SRC [OUT]`` with ``RVO2_SRC`` a folder holding
RVO2 2.0's C++ sources (``Agent.cpp``, ``KdTree.cpp``, ``RVOSimulator.cpp``, ... as shipped in
the ``src/`` folder of the Python-RVO2 binding, the RVO2 version of the shared fixture). It builds
``driver.cpp`` (one ``doStep`` per case, read from stdin) against them with g++, draws the cases
(seed 0) and stores them in the layout of ``orca_rvo2_obstacles.npz`` (agents padded to 16, up
to 4 polygons of up to 4 vertices) with RVO2's ``new_vel``.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
KEYS = ("pos", "vel", "pref", "radius", "max_speed", "n", "obst", "obst_nv", "n_obst",
        "neighbor_dist", "max_neighbors", "time_horizon", "time_horizon_obst", "dt")


def polygon(rng: np.random.Generator) -> np.ndarray:
    """A random rectangle, triangle or wall segment, counterclockwise."""
    kind = rng.integers(3)
    c = rng.uniform(-3, 3, 2)
    a = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    if kind == 0:
        w, h = rng.uniform(0.3, 2.0, 2)
        v = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
    elif kind == 1:
        ang = np.sort(rng.uniform(0, 2 * np.pi, 3))
        if np.ptp(np.diff(np.r_[ang, ang[0] + 2 * np.pi])) > 2.5:
            ang = np.array([0.0, 2.1, 4.2]) + ang[0]
        v = rng.uniform(0.5, 1.2) * np.stack((np.cos(ang), np.sin(ang)), -1)
    else:
        half = rng.uniform(0.5, 3.0) / 2
        v = np.array([[-half, 0.0], [half, 0.0]])
    return c + v @ rot.T


def make(seed: int = 0, cases: int = 300, n_pad: int = 16, p_pad: int = 4,
         v_pad: int = 4) -> dict[str, np.ndarray]:
    """The cases: 70% of the agents placed at a vertex or edge point, offset by -0.5..1.5 radii."""
    rng = np.random.default_rng(seed)
    d: dict[str, list] = {k: [] for k in KEYS}
    for _ in range(cases):
        p = int(rng.integers(1, p_pad + 1))
        obst = np.zeros((p_pad, v_pad, 2))
        nv = np.zeros(p_pad, dtype=np.int64)
        for k in range(p):
            v = polygon(rng)
            obst[k, :len(v)] = v
            nv[k] = len(v)
        n = int(rng.integers(2, n_pad + 1))
        radius = rng.uniform(0.2, 0.5, n_pad)
        pos = rng.uniform(-4, 4, (n_pad, 2))
        for i in range(n):
            if rng.random() < 0.7:
                k = int(rng.integers(p))
                m = nv[k]
                e = int(rng.integers(m if m > 2 else 1))
                a, b = obst[k, e], obst[k, (e + 1) % m]
                q = a + rng.choice([0.0, 1.0, rng.random()]) * (b - a)
                ang = rng.uniform(0, 2 * np.pi)
                off = radius[i] * rng.uniform(-0.5, 1.5)
                pos[i] = q + off * np.array([np.cos(ang), np.sin(ang)])
        vel = rng.uniform(-1, 1, (n_pad, 2))
        speed = rng.uniform(0.5, 1.5, n_pad)
        ang = rng.uniform(0, 2 * np.pi, n_pad)
        pref = (speed[:, None] * rng.uniform(0.5, 1.2, (n_pad, 1))
                * np.stack((np.cos(ang), np.sin(ang)), -1))
        mask = np.arange(n_pad) < n
        row = dict(pos=pos * mask[:, None], vel=vel * mask[:, None], pref=pref * mask[:, None],
                   radius=radius * mask, max_speed=speed * mask, n=n, obst=obst, obst_nv=nv,
                   n_obst=p)
        row["neighbor_dist"] = rng.uniform(3, 10)
        row["max_neighbors"] = int(rng.integers(2, 11))
        row["time_horizon"] = rng.uniform(1, 5)
        row["time_horizon_obst"] = rng.uniform(0.5, 5)
        row["dt"] = rng.choice([0.1, 0.25])
        for key in KEYS:
            d[key].append(row[key])
    return {k: np.array(v) for k, v in d.items()}


def rvo2_step(d: dict[str, np.ndarray], driver: str) -> np.ndarray:
    """RVO2's new velocities ``[S, N, 2]`` for the cases (the driver's text protocol)."""
    lines = [str(len(d["n"]))]
    for s in range(len(d["n"])):
        n, p = int(d["n"][s]), int(d["n_obst"][s])
        params = [float(d[k][s]) for k in ("neighbor_dist", "time_horizon", "time_horizon_obst",
                                           "dt")]
        lines.append(f"{n} {p} {params[0]!r} {int(d['max_neighbors'][s])} {params[1]!r} "
                     f"{params[2]!r} {params[3]!r}")
        for i in range(n):
            vals = [*d["pos"][s, i], *d["vel"][s, i], *d["pref"][s, i], d["radius"][s, i],
                    d["max_speed"][s, i]]
            lines.append(" ".join(repr(float(v)) for v in vals))
        for k in range(p):
            nv = int(d["obst_nv"][s, k])
            lines.append(f"{nv} " + " ".join(repr(float(v)) for v in d["obst"][s, k, :nv].ravel()))
    out = subprocess.run([driver], input="\n".join(lines) + "\n", capture_output=True, text=True,
                         check=True).stdout.split()
    vals = np.array([float(x) for x in out]).reshape(-1, 2)
    new = np.zeros_like(d["pos"])
    k = 0
    for s in range(len(d["n"])):
        n = int(d["n"][s])
        new[s, :n] = vals[k:k + n]
        k += n
    return new


def main() -> None:
    src = Path(sys.argv[1])
    default = HERE.parent / "orca_rvo2_obstacle_collisions.npz"
    out = Path(sys.argv[2]) if len(sys.argv) > 2 else default
    with tempfile.TemporaryDirectory() as tmp:
        driver = str(Path(tmp) / "driver")
        subprocess.run(["g++", "-O2", "-ffp-contract=off", f"-I{src}", str(HERE / "driver.cpp"),
                        *map(str, sorted(src.glob("*.cpp"))), "-o", driver], check=True)
        d = make(0, 300)
        d["new_vel"] = rvo2_step(d, driver)
    np.savez_compressed(out, **d)


if __name__ == "__main__":
    main()
