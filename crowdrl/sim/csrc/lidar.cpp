// Native CPU backend of crowdrl.sim.lidar.lidar_scan: a 2-D lidar against static obstacles and
// human discs.
//
// For each batch element s and ray r (unit direction u, from the torch code, so both backends
// cast the same rays) from origin o:
//   range = min(max_range, first obstacle edge hit, first human disc hit), 0 inside a polygon,
// with the torch code's expressions: an edge a -> b is hit where the segment o -> o + max_range u
// crosses it (parameter t in [0, 1], range t * max_range; parallel never hits); a disc (c, rho)
// at b - sqrt(b^2 - (|w|^2 - rho^2)), w = c - o, b = w.u, 0 when o is inside it. One pass per
// ray instead of [B, R, P, V] temporaries; agrees with the torch function to rounding.
//
// op crowdrl_lidar::lidar_scan(origin [S,2], dirs [S,R,2], obstacles [S,P,V,2],
//     obstacle_vertices [S,P] int64, human_pos [S,N,2], human_radius [S,N], human_mask [S,N] bool,
//     float max_range) -> ranges [S,R]; contiguous CPU tensors of one float dtype (P or N may be 0).

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include "../../csrc/tensor_checks.h"

#include <algorithm>
#include <cmath>
#include <cstdint>

namespace {

template <typename T>
struct Scene {
  const T *origin, *dirs, *verts, *hpos, *hrad;
  const int64_t* counts;
  const bool* hmask;
  int64_t r, p, v, n;
  T maxRange;
};

// Whether o is inside the convex polygon (counterclockwise, nv >= 3 vertices).
template <typename T>
bool inside(T ox, T oy, const T* vt, int64_t nv) {
  if (nv < 3) return false;
  for (int64_t e = 0; e < nv; ++e) {
    const int64_t f = e + 1 < nv ? e + 1 : 0;
    const T ex = vt[2 * f] - vt[2 * e], ey = vt[2 * f + 1] - vt[2 * e + 1];
    if (ex * (oy - vt[2 * e + 1]) - ey * (ox - vt[2 * e]) < T(0)) return false;
  }
  return true;
}

template <typename T>
void scan(const Scene<T>& sc, int64_t s, T* out) {
  const T ox = sc.origin[2 * s], oy = sc.origin[2 * s + 1];
  const T* verts = sc.verts + 2 * sc.v * sc.p * s;
  const int64_t* counts = sc.counts + sc.p * s;
  bool in = false;
  for (int64_t q = 0; q < sc.p && !in; ++q) in = inside(ox, oy, verts + 2 * sc.v * q, counts[q]);
  for (int64_t k = 0; k < sc.r; ++k) {
    const T ux = sc.dirs[2 * (s * sc.r + k)], uy = sc.dirs[2 * (s * sc.r + k) + 1];
    T best = in ? T(0) : sc.maxRange;
    const T rx = (ox + sc.maxRange * ux) - ox, ry = (oy + sc.maxRange * uy) - oy;
    for (int64_t q = 0; q < sc.p && best > T(0); ++q) {
      const int64_t nv = counts[q];
      const T* vt = verts + 2 * sc.v * q;
      const int64_t edges = nv == 2 ? 1 : nv;
      for (int64_t e = 0; e < edges; ++e) {
        const int64_t f = e + 1 < nv ? e + 1 : 0;
        const T ax = vt[2 * e], ay = vt[2 * e + 1];
        const T sx = vt[2 * f] - ax, sy = vt[2 * f + 1] - ay;
        const T wx = ax - ox, wy = ay - oy;
        const T denom = rx * sy - ry * sx;
        if (denom == T(0)) continue;
        const T t = (wx * sy - wy * sx) / denom;
        const T u = (wx * ry - wy * rx) / denom;
        if (t >= T(0) && t <= T(1) && u >= T(0) && u <= T(1)) best = std::min(best, t * sc.maxRange);
      }
    }
    for (int64_t j = 0; j < sc.n; ++j) {
      const int64_t h = s * sc.n + j;
      if (!sc.hmask[h]) continue;
      const T wx = sc.hpos[2 * h] - ox, wy = sc.hpos[2 * h + 1] - oy;
      const T b = wx * ux + wy * uy;
      const T c = (wx * wx + wy * wy) - sc.hrad[h] * sc.hrad[h];
      const T disc = b * b - c;
      const T t = b - std::sqrt(std::max(disc, T(0)));
      if (c <= T(0)) {
        best = T(0);
      } else if (disc >= T(0) && t >= T(0)) {
        best = std::min(best, t);
      }
    }
    out[s * sc.r + k] = best;
  }
}

at::Tensor lidarScan(const at::Tensor& origin, const at::Tensor& dirs, const at::Tensor& obstacles,
                     const at::Tensor& counts, const at::Tensor& human_pos,
                     const at::Tensor& human_radius, const at::Tensor& human_mask,
                     double max_range) {
  TORCH_CHECK(origin.dim() == 2 && dirs.dim() == 3 && obstacles.dim() == 4 &&
                  human_pos.dim() == 3,
              "origin [S,2], dirs [S,R,2], obstacles [S,P,V,2] and human_pos [S,N,2] required");
  const int64_t s = origin.size(0), r = dirs.size(1), p = obstacles.size(1);
  const int64_t v = obstacles.size(2), n = human_pos.size(1);
  const auto dtype = origin.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "float32 or float64 required");
  const auto check = &crowdrl::checkTensor;
  check(origin, "origin", {s, 2}, dtype);
  check(dirs, "dirs", {s, r, 2}, dtype);
  check(obstacles, "obstacles", {s, p, v, 2}, dtype);
  check(counts, "obstacle_vertices", {s, p}, at::kLong);
  check(human_pos, "human_pos", {s, n, 2}, dtype);
  check(human_radius, "human_radius", {s, n}, dtype);
  check(human_mask, "human_mask", {s, n}, at::kBool);
  at::Tensor out = at::empty({s, r}, origin.options());
  // ~R (P V + N) * 5 ns per element: parallel only above ~1 ms of work
  const int64_t per = std::max<int64_t>(1, r * (p * v + n));
  const int64_t grain = std::max<int64_t>(1, 200000 / per);
  AT_DISPATCH_FLOATING_TYPES(dtype, "lidar_scan", [&] {
    const Scene<scalar_t> sc{origin.const_data_ptr<scalar_t>(), dirs.const_data_ptr<scalar_t>(),
                             obstacles.const_data_ptr<scalar_t>(),
                             human_pos.const_data_ptr<scalar_t>(),
                             human_radius.const_data_ptr<scalar_t>(),
                             counts.const_data_ptr<int64_t>(), human_mask.const_data_ptr<bool>(),
                             r, p, v, n, scalar_t(max_range)};
    scalar_t* o = out.mutable_data_ptr<scalar_t>();
    at::parallel_for(0, s, grain, [&](int64_t s0, int64_t s1) {
      for (int64_t b = s0; b < s1; ++b) scan(sc, b, o);
    });
  });
  return out;
}

}  // namespace

TORCH_LIBRARY(crowdrl_lidar, m) {
  m.def(
      "lidar_scan(Tensor origin, Tensor dirs, Tensor obstacles, Tensor obstacle_vertices, "
      "Tensor human_pos, Tensor human_radius, Tensor human_mask, float max_range) -> Tensor");
}

TORCH_LIBRARY_IMPL(crowdrl_lidar, CPU, m) { m.impl("lidar_scan", &lidarScan); }
