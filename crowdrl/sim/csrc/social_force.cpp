// Native CPU backend of crowdrl.sim.social_force: the reference's isotropic social force.
//
// For each agent i of batch element s (parallel over s with at::parallel_for):
//   v_des = (g_i - p_i) / max(|g_i - p_i|, 1e-12) * v_pref_i
//   f     = KI (v_des - v_i) + sum_{j != i, mask_j} A exp((r_i + r_j - d_ij) / B) (p_i - p_j) / d_ij
//   v_i'  = clip_norm(v_i + f dt, v_pref_i)      (active_i; inactive agents keep v_i)
// and zero velocity for masked-out agents. One pass over the pairs instead of ~25 torch kernels
// over [S, N, N] temporaries. The torch function is the reference (and the CUDA path); the two
// agree to rounding (sums in a different order), not bit for bit.
//
// op crowdrl_sf::social_force_velocities(pos [S,N,2], vel [S,N,2], goal [S,N,2], radius [S,N],
//     v_pref [S,N], mask [S,N] bool, active [S,N] bool, float A, float B, float KI, float dt)
//     -> new_vel [S,N,2]; contiguous CPU tensors of one float dtype (except the masks).
// op crowdrl_sf::social_force_velocities_obst(the same ..., obstacles [S,P,V,2],
//     obstacle_vertices [S,P] int64, float wall_A, float wall_B): plus the wall term
//     sum_W wall_A exp((r_i - d_iW) / wall_B) n_iW against the nearest point of each polygon
//     (crowdrl.sim.social_force.wall_force; d_iW negative inside, n_iW the outward normal),
//     each env's edges gathered once and the term vectorised over its agents (addWalls).

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty_like.h>
#include <torch/library.h>

#include "../../csrc/polygon_edges.h"
#include "../../csrc/tensor_checks.h"
#include "../../csrc/vec_math.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define SF_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define SF_CLONES
#endif

namespace {

using namespace crowdrl::vec;  // VT, vload, vstore, vexp

// w_j = A exp((ra + r_j - d_j) / B) / max(d_j, 1e-12) and the offsets (dx_j, dy_j) for m
// partners: branch-free loops (the masks enter as 0/1 weights) and the shared vector exp
// (crowdrl/csrc/vec_math.h), so all of it vectorises. `w` and `scale` hold m rounded up to
// whole vectors (the lanes past m are computed and ignored).
template <typename T>
inline void pairWeights(T px, T py, T ra, const T* pos, const T* radius, const T* keep, int64_t m,
                        T A, T B, T* w, T* scale, T* dxs, T* dys) {
  for (int64_t j = 0; j < m; ++j) {
    const T dx = px - pos[2 * j], dy = py - pos[2 * j + 1];
    const T d = std::sqrt(dx * dx + dy * dy);
    const T dc = d > T(1e-12) ? d : T(1e-12);
    w[j] = (ra + radius[j] - d) / B;
    scale[j] = keep[j] * (A / dc);
    dxs[j] = dx;
    dys[j] = dy;
  }
  for (int64_t j = 0; j < m; j += VT<T>::W) vstore(w + j, vexp(vload(w + j)));
  for (int64_t j = 0; j < m; ++j) w[j] *= scale[j];
}

// Static obstacles of one call (verts == nullptr: none): [S, P, V, 2] vertices, [S, P] counts.
template <typename T>
struct Walls {
  const T* verts = nullptr;
  const int64_t* counts = nullptr;
  int64_t p = 0, v = 0;
  T A = T(0), B = T(1);
};

// The valid edges of one batch element's polygons, computed once for all its agents: per edge
// (a_x, a_y, e_x, e_y, max(|e|^2, min)) with e = b - a (a wall segment has one edge), and per
// polygon its edge range and whether it is a polygon (3+ vertices: it has an inside).
template <typename T>
struct WallEdges {
  std::vector<T> edges;  // [E, 5]: start (x, y), direction (x, y), |direction|^2
  std::vector<int64_t> first;  // [Q + 1]
  std::vector<char> closed;  // [Q]
  int64_t q = 0;

  void gather(const Walls<T>& walls, int64_t s) {
    edges.resize(5 * walls.p * walls.v);
    first.resize(walls.p + 1);
    closed.resize(walls.p);
    q = 0;
    first[0] = 0;
    T* ed = edges.data();
    crowdrl::poly::forEachEdge(
        walls.verts + 2 * walls.v * walls.p * s, walls.counts + walls.p * s, walls.p, walls.v,
        [&](T ax, T ay, T ex, T ey) {
          ed[0] = ax;
          ed[1] = ay;
          ed[2] = ex;
          ed[3] = ey;
          ed[4] = std::max(ex * ex + ey * ey, std::numeric_limits<T>::min());
          ed += 5;
        },
        [&](const T*, int64_t nv, int64_t, int64_t end) {
          closed[q] = nv >= 3;
          first[++q] = end;
        });
  }
};

// Adds the wall term of every polygon of `wall` on the agents at `px`, `py` with radii `ra`
// (n of them, the arrays padded to a whole number of vectors, np) to `fx`, `fy`, in polygon
// order. Per polygon the nearest point is the first edge's of least squared distance (one
// square root per polygon and agent instead of one per edge; the same point unless two edges'
// distances tie after the square root), and an agent on the boundary (distance 0) gets none;
// the projection keeps its division (a product by 1 / |e|^2 puts a point on the edge a rounding
// error off it, and a wall at distance ~1e-8 pushes with ~1e8). Branch-free loops over the
// agents, so they vectorise; the exp is the shared vector one (crowdrl/csrc/vec_math.h). `buf`
// holds 6 np-long scratch rows.
template <typename T>
inline void addWalls(const T* px, const T* py, const T* ra, int64_t n, int64_t np,
                     const WallEdges<T>& wall, T A, T B, T* fx, T* fy, T* buf) {
  T *best = buf, *qx = buf + np, *qy = buf + 2 * np, *ins = buf + 3 * np, *arg = buf + 4 * np,
    *sgn = buf + 5 * np;
  const T inf = std::numeric_limits<T>::infinity();
  for (int64_t q = 0; q < wall.q; ++q) {
    const T closed = wall.closed[q] ? T(1) : T(0);
    for (int64_t j = 0; j < np; ++j) {
      best[j] = inf;
      qx[j] = T(0);
      qy[j] = T(0);
      ins[j] = closed;
    }
    for (int64_t e = wall.first[q]; e < wall.first[q + 1]; ++e) {
      const T* ed = wall.edges.data() + 5 * e;
      const T ax = ed[0], ay = ed[1], ex = ed[2], ey = ed[3], len = ed[4];
      for (int64_t j = 0; j < np; ++j) {
        T t = ((px[j] - ax) * ex + (py[j] - ay) * ey) / len;
        t = t < T(0) ? T(0) : t;
        t = T(1) < t ? T(1) : t;
        const T cx = ax + t * ex, cy = ay + t * ey;
        const T dx = px[j] - cx, dy = py[j] - cy;
        const T d2 = dx * dx + dy * dy;
        const bool nearer = d2 < best[j];
        best[j] = nearer ? d2 : best[j];
        qx[j] = nearer ? cx : qx[j];
        qy[j] = nearer ? cy : qy[j];
        ins[j] = ex * (py[j] - ay) - ey * (px[j] - ax) >= T(0) ? ins[j] : T(0);
      }
    }
    for (int64_t j = 0; j < np; ++j) {
      best[j] = std::sqrt(best[j]);  // the nearest point's distance (sqrt(inf) = inf)
      sgn[j] = ins[j] > T(0) ? T(-1) : T(1);
      arg[j] = (ra[j] - sgn[j] * best[j]) / B;
    }
    for (int64_t j = 0; j < np; j += VT<T>::W) vstore(arg + j, vexp(vload(arg + j)));
    for (int64_t j = 0; j < n; ++j) {
      const bool ok = best[j] > T(0) && best[j] < inf;  // not on the boundary, an edge seen
      const T w = ok ? A * arg[j] * (sgn[j] / best[j]) : T(0);
      fx[j] += w * (px[j] - qx[j]);
      fy[j] += w * (py[j] - qy[j]);
    }
  }
}

template <typename T>
inline void solveImpl(const T* pos, const T* vel, const T* goal, const T* radius,
                      const T* v_pref, const bool* mask, const bool* active, T A, T B, T KI,
                      T dt, T* out, int64_t s0, int64_t s1, int64_t n, const Walls<T>& walls) {
  const T tiny = T(1e-12);
  std::vector<T> fx(n), fy(n), keep(n), dxs(n), dys(n);
  std::vector<T> w(n + VT<T>::W), scale(n + VT<T>::W);  // whole vectors for vexp
  WallEdges<T> wall;
  const int64_t np = (n + VT<T>::W - 1) / VT<T>::W * VT<T>::W;
  std::vector<T> wpos(walls.verts != nullptr ? 3 * np : 0, T(0)), wbuf(wpos.size() * 2);
  for (int64_t s = s0; s < s1; ++s) {
    const int64_t o = s * n;
    for (int64_t i = 0; i < n; ++i) {
      fx[i] = T(0);
      fy[i] = T(0);
      keep[i] = mask[o + i] ? T(1) : T(0);
    }
    // repulsion: w_ij is symmetric, so each pair once (i < j), pushed onto both agents
    for (int64_t i = 0; i + 1 < n; ++i) {
      const int64_t a = o + i;
      if (!mask[a]) continue;
      const int64_t m = n - i - 1;
      pairWeights(pos[2 * a], pos[2 * a + 1], radius[a], pos + 2 * (a + 1), radius + a + 1,
                  keep.data() + i + 1, m, A, B, w.data(), scale.data(), dxs.data(), dys.data());
      T sx = T(0), sy = T(0);
      for (int64_t j = 0; j < m; ++j) {
        const T wx = w[j] * dxs[j], wy = w[j] * dys[j];
        sx += wx;
        sy += wy;
        fx[i + 1 + j] -= wx;
        fy[i + 1 + j] -= wy;
      }
      fx[i] += sx;
      fy[i] += sy;
    }
    if (walls.verts != nullptr) {  // the wall term of every polygon, vectorised over agents
      wall.gather(walls, s);
      for (int64_t i = 0; i < n; ++i) {
        wpos[i] = pos[2 * (o + i)];
        wpos[np + i] = pos[2 * (o + i) + 1];
        wpos[2 * np + i] = radius[o + i];
      }
      addWalls(wpos.data(), wpos.data() + np, wpos.data() + 2 * np, n, np, wall, walls.A,
               walls.B, fx.data(), fy.data(), wbuf.data());
    }
    for (int64_t i = 0; i < n; ++i) {
      const int64_t a = o + i;
      T* res = out + 2 * a;
      const T vx = vel[2 * a], vy = vel[2 * a + 1];
      if (!mask[a]) {
        res[0] = T(0);
        res[1] = T(0);
        continue;
      }
      if (!active[a]) {
        res[0] = vx;
        res[1] = vy;
        continue;
      }
      const T gx = goal[2 * a] - pos[2 * a], gy = goal[2 * a + 1] - pos[2 * a + 1];
      const T dg = std::max(std::sqrt(gx * gx + gy * gy), tiny);
      const T fgx = KI * (gx / dg * v_pref[a] - vx);
      const T fgy = KI * (gy / dg * v_pref[a] - vy);
      T nx = vx + (fgx + fx[i]) * dt, ny = vy + (fgy + fy[i]) * dt;
      const T norm = std::sqrt(nx * nx + ny * ny);
      if (norm > v_pref[a]) {
        const T scale = v_pref[a] / std::max(norm, tiny);
        nx *= scale;
        ny *= scale;
      }
      res[0] = nx;
      res[1] = ny;
    }
  }
}

// one entry point per dtype, compiled for AVX-512 / AVX2 / baseline (dispatch at load time)
SF_CLONES void solve(const float* pos, const float* vel, const float* goal, const float* radius,
                     const float* v_pref, const bool* mask, const bool* active, float A, float B,
                     float KI, float dt, float* out, int64_t s0, int64_t s1, int64_t n,
                     const Walls<float>& walls) {
  solveImpl(pos, vel, goal, radius, v_pref, mask, active, A, B, KI, dt, out, s0, s1, n, walls);
}

SF_CLONES void solve(const double* pos, const double* vel, const double* goal,
                     const double* radius, const double* v_pref, const bool* mask,
                     const bool* active, double A, double B, double KI, double dt, double* out,
                     int64_t s0, int64_t s1, int64_t n, const Walls<double>& walls) {
  solveImpl(pos, vel, goal, radius, v_pref, mask, active, A, B, KI, dt, out, s0, s1, n, walls);
}

at::Tensor socialForceImpl(const at::Tensor& pos, const at::Tensor& vel, const at::Tensor& goal,
                           const at::Tensor& radius, const at::Tensor& v_pref,
                           const at::Tensor& mask, const at::Tensor& active, double A, double B,
                           double KI, double dt, const at::Tensor& obstacles,
                           const at::Tensor& counts, double wallA, double wallB) {
  TORCH_CHECK(pos.dim() == 3 && pos.size(2) == 2, "pos must be [S, N, 2]");
  const int64_t S = pos.size(0), n = pos.size(1);
  const auto dtype = pos.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "float32 or float64 required");
  const auto check = &crowdrl::checkTensor;
  check(pos, "pos", {S, n, 2}, dtype);
  check(vel, "vel", {S, n, 2}, dtype);
  check(goal, "goal", {S, n, 2}, dtype);
  check(radius, "radius", {S, n}, dtype);
  check(v_pref, "v_pref", {S, n}, dtype);
  check(mask, "mask", {S, n}, at::kBool);
  check(active, "active", {S, n}, at::kBool);
  if (obstacles.defined()) {
    TORCH_CHECK(obstacles.dim() == 4, "obstacles must be [S, P, V, 2]");
    check(obstacles, "obstacles", {S, obstacles.size(1), obstacles.size(2), 2}, dtype);
    check(counts, "obstacle_vertices", {S, obstacles.size(1)}, at::kLong);
  }
  at::Tensor out = at::empty_like(pos);
  const int64_t grain = std::max<int64_t>(1, 4096 / std::max<int64_t>(1, n * n));
  AT_DISPATCH_FLOATING_TYPES(dtype, "social_force_velocities", [&] {
    Walls<scalar_t> walls;
    if (obstacles.defined()) {
      walls = Walls<scalar_t>{obstacles.data_ptr<scalar_t>(), counts.data_ptr<int64_t>(),
                              obstacles.size(1), obstacles.size(2), scalar_t(wallA),
                              scalar_t(wallB)};
    }
    at::parallel_for(0, S, grain, [&](int64_t s0, int64_t s1) {
      solve(pos.data_ptr<scalar_t>(), vel.data_ptr<scalar_t>(), goal.data_ptr<scalar_t>(),
            radius.data_ptr<scalar_t>(), v_pref.data_ptr<scalar_t>(), mask.data_ptr<bool>(),
            active.data_ptr<bool>(), scalar_t(A), scalar_t(B), scalar_t(KI), scalar_t(dt),
            out.data_ptr<scalar_t>(), s0, s1, n, walls);
    });
  });
  return out;
}

at::Tensor socialForceVelocities(const at::Tensor& pos, const at::Tensor& vel,
                                 const at::Tensor& goal, const at::Tensor& radius,
                                 const at::Tensor& v_pref, const at::Tensor& mask,
                                 const at::Tensor& active, double A, double B, double KI,
                                 double dt) {
  return socialForceImpl(pos, vel, goal, radius, v_pref, mask, active, A, B, KI, dt,
                         at::Tensor(), at::Tensor(), 0.0, 1.0);
}

at::Tensor socialForceVelocitiesObst(const at::Tensor& pos, const at::Tensor& vel,
                                     const at::Tensor& goal, const at::Tensor& radius,
                                     const at::Tensor& v_pref, const at::Tensor& mask,
                                     const at::Tensor& active, double A, double B, double KI,
                                     double dt, const at::Tensor& obstacles,
                                     const at::Tensor& obstacle_vertices, double wall_A,
                                     double wall_B) {
  return socialForceImpl(pos, vel, goal, radius, v_pref, mask, active, A, B, KI, dt, obstacles,
                         obstacle_vertices, wall_A, wall_B);
}

}  // namespace

TORCH_LIBRARY(crowdrl_sf, m) {
  m.def(
      "social_force_velocities(Tensor pos, Tensor vel, Tensor goal, Tensor radius, "
      "Tensor v_pref, Tensor mask, Tensor active, float A, float B, float KI, float dt) -> Tensor");
  m.def(
      "social_force_velocities_obst(Tensor pos, Tensor vel, Tensor goal, Tensor radius, "
      "Tensor v_pref, Tensor mask, Tensor active, float A, float B, float KI, float dt, "
      "Tensor obstacles, Tensor obstacle_vertices, float wall_A, float wall_B) -> Tensor");
}

TORCH_LIBRARY_IMPL(crowdrl_sf, CPU, m) {
  m.impl("social_force_velocities", &socialForceVelocities);
  m.impl("social_force_velocities_obst", &socialForceVelocitiesObst);
}
