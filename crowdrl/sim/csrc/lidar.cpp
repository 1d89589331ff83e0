// Native CPU backend of crowdrl.sim.lidar.lidar_scan (a 2-D lidar against static obstacles and
// human discs), crowdrl.sim.lidar.line_of_sight and crowdrl.sim.obstacles.point_distance.
//
// lidar_scan: for each batch element s and ray r (unit direction u, from the torch code, so both
// backends cast the same rays) from origin o:
//   range = min(max_range, first obstacle edge hit, first human disc hit), 0 inside a polygon,
// with the torch code's expressions: an edge a -> b is hit where the segment o -> o + max_range u
// crosses it (parameter t in [0, 1], range t * max_range; parallel never hits); a disc (c, rho)
// at b - sqrt(b^2 - (|w|^2 - rho^2)), w = c - o, b = w.u, 0 when o is inside it. Per batch
// element, every valid edge and disc is tested against all rays at once (scanRays, vectorised
// over the rays) instead of [B, R, P, V] temporaries; it agrees with the torch function to
// rounding.
//
// op crowdrl_lidar::lidar_scan(origin [S,2], dirs [S,R,2], obstacles [S,P,V,2],
//     obstacle_vertices [S,P] int64, human_pos [S,N,2], human_radius [S,N], human_mask [S,N] bool,
//     float max_range) -> ranges [S,R]; contiguous CPU tensors of one float dtype (P or N may be 0).
// op crowdrl_lidar::line_of_sight(origin [S,2], targets [S,N,2], obstacles, obstacle_vertices)
//     -> [S,N] bool: the segment origin -> target crosses no obstacle edge (touching counts).
// op crowdrl_lidar::point_distance(points [S,M,2], obstacles, obstacle_vertices) -> [S,M]:
//     distance to the nearest polygon (0 inside one, inf without any).

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include "../../csrc/polygon_edges.h"
#include "../../csrc/tensor_checks.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define LIDAR_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define LIDAR_CLONES
#endif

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

// Whether the segment p0 -> p0 + (rx, ry) crosses the edge a -> a + (sx, sy), with w = a - p0:
// the torch code's segment_intersection (t, u in [0, 1] for t = det(w, s) / det(r, s),
// u = det(w, r) / det(r, s); parallel never hits), tested on the numerators.
template <typename T>
inline bool crosses(T rx, T ry, T sx, T sy, T wx, T wy, T& tn, T& denom) {
  denom = rx * sy - ry * sx;
  if (denom == T(0)) return false;
  tn = wx * sy - wy * sx;
  const T un = wx * ry - wy * rx;
  if (denom > T(0)) return tn >= T(0) && tn <= denom && un >= T(0) && un <= denom;
  return tn <= T(0) && tn >= denom && un <= T(0) && un >= denom;
}

// The obstacles of one batch element: the valid edges as (a, b - a) (a wall segment has one
// edge, a polygon nv) with each polygon's edge range and, if asked (`circles`), a circle holding
// it (centre, radius padded so rounding never puts a vertex outside), which lets a segment that
// passes the circle skip the polygon's edges (line_of_sight's cull: every edge test that counts
// is made; the scan tests all edges and needs no circles).
template <typename T>
struct Polys {
  std::vector<T> edges, circles;  // [E, 4]; [Q, 3] (cx, cy, radius)
  std::vector<int64_t> first;  // [Q + 1] edge ranges
  int64_t q = 0;

  Polys(int64_t p, int64_t v) : edges(4 * p * v), circles(3 * p), first(p + 1) {}

  void gather(const T* verts, const int64_t* counts, int64_t p, int64_t v, bool circled) {
    q = 0;
    first[0] = 0;
    T* ed = edges.data();
    crowdrl::poly::forEachEdge(
        verts, counts, p, v,
        [&](T ax, T ay, T ex, T ey) {
          ed[0] = ax;
          ed[1] = ay;
          ed[2] = ex;
          ed[3] = ey;
          ed += 4;
        },
        [&](const T* vt, int64_t nv, int64_t, int64_t end) {
          if (circled) circle(vt, nv, q);
          first[++q] = end;
        });
  }

  // polygon `slot`'s circle from its nv vertices vt (centroid, farthest vertex, padded)
  void circle(const T* vt, int64_t nv, int64_t slot) {
    T cx = T(0), cy = T(0);
    for (int64_t e = 0; e < nv; ++e) {
      cx += vt[2 * e];
      cy += vt[2 * e + 1];
    }
    cx /= T(nv);
    cy /= T(nv);
    T rad = T(0);
    for (int64_t e = 0; e < nv; ++e) {
      const T dx = vt[2 * e] - cx, dy = vt[2 * e + 1] - cy;
      rad = std::max(rad, std::sqrt(dx * dx + dy * dy));
    }
    circles[3 * slot] = cx;
    circles[3 * slot + 1] = cy;
    circles[3 * slot + 2] = rad * T(1.001) + T(1e-4) * (std::abs(cx) + std::abs(cy) + T(1));
  }
};

// Whether the segment p0 -> p0 + (rx, ry) passes within rad of the centre (cx, cy) - p0 =
// (wx, wy), i.e. may cross a polygon inside that circle.
template <typename T>
inline bool nearSegment(T rx, T ry, T wx, T wy, T rad) {
  const T len = rx * rx + ry * ry;
  T t = len > T(0) ? (wx * rx + wy * ry) / len : T(0);
  t = std::min(std::max(t, T(0)), T(1));
  const T dx = wx - t * rx, dy = wy - t * ry;
  return dx * dx + dy * dy <= rad * rad;
}

// One batch element's scan, vectorised over the rays: every valid edge and every masked-in
// human disc is tested against all rays in branch-free loops, each hit lowering the ray's range
// (a minimum, so the order of the tests does not change it). `buf` holds 4 R scratch values.
template <typename T>
inline void scanRaysImpl(const Scene<T>& sc, int64_t s, T* best, Polys<T>& polys, T* buf) {
  const T ox = sc.origin[2 * s], oy = sc.origin[2 * s + 1], range = sc.maxRange;
  const int64_t nr = sc.r;
  const T* verts = sc.verts + 2 * sc.v * sc.p * s;
  const int64_t* counts = sc.counts + sc.p * s;
  bool in = false;
  for (int64_t q = 0; q < sc.p && !in; ++q) in = inside(ox, oy, verts + 2 * sc.v * q, counts[q]);
  for (int64_t j = sc.n * s; j < sc.n * (s + 1) && !in; ++j) {  // or inside a human disc
    const T wx = sc.hpos[2 * j] - ox, wy = sc.hpos[2 * j + 1] - oy;
    in = sc.hmask[j] && (wx * wx + wy * wy) - sc.hrad[j] * sc.hrad[j] <= T(0);
  }
  for (int64_t k = 0; k < nr; ++k) best[k] = in ? T(0) : range;
  if (in) return;
  T *ux = buf, *uy = buf + nr, *rx = buf + 2 * nr, *ry = buf + 3 * nr;
  const T* d = sc.dirs + 2 * nr * s;
  for (int64_t k = 0; k < nr; ++k) {
    ux[k] = d[2 * k];
    uy[k] = d[2 * k + 1];
    rx[k] = (ox + range * ux[k]) - ox;
    ry[k] = (oy + range * uy[k]) - oy;
  }
  polys.gather(verts, counts, sc.p, sc.v, false);
  const T* edges = polys.edges.data();
  for (int64_t e = 0; e < polys.first[polys.q]; ++e) {
    const T wx = edges[4 * e] - ox, wy = edges[4 * e + 1] - oy;
    const T sx = edges[4 * e + 2], sy = edges[4 * e + 3];
    for (int64_t k = 0; k < nr; ++k) {  // the segment o -> o + r crosses the edge (crosses())
      const T denom = rx[k] * sy - ry[k] * sx;
      const T tn = wx * sy - wy * sx, un = wx * ry[k] - wy * rx[k];
      const bool hit = (denom > T(0) && tn >= T(0) && tn <= denom && un >= T(0) && un <= denom) ||
                       (denom < T(0) && tn <= T(0) && tn >= denom && un <= T(0) && un >= denom);
      const T at = (tn / denom) * range;
      best[k] = hit && at < best[k] ? at : best[k];
    }
  }
  for (int64_t j = sc.n * s; j < sc.n * (s + 1); ++j) {
    if (!sc.hmask[j]) continue;
    const T wx = sc.hpos[2 * j] - ox, wy = sc.hpos[2 * j + 1] - oy;
    const T c = (wx * wx + wy * wy) - sc.hrad[j] * sc.hrad[j];  // > 0: the origin is outside
    for (int64_t k = 0; k < nr; ++k) {
      const T b = wx * ux[k] + wy * uy[k];
      const T disc = b * b - c;
      const T t = b - std::sqrt(disc);  // NaN where disc < 0: not a hit
      const bool hit = disc >= T(0) && b >= T(0) && t >= T(0) && t < best[k];
      best[k] = hit ? t : best[k];
    }
  }
}

// one entry point per dtype, compiled for AVX-512 / AVX2 / baseline (dispatch at load time; no
// FMA contraction, -ffp-contract=off, so every variant gives the same bits)
LIDAR_CLONES void scanRays(const Scene<float>& sc, int64_t s, float* best, Polys<float>& polys,
                           float* buf) {
  scanRaysImpl(sc, s, best, polys, buf);
}

LIDAR_CLONES void scanRays(const Scene<double>& sc, int64_t s, double* best,
                           Polys<double>& polys, double* buf) {
  scanRaysImpl(sc, s, best, polys, buf);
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
      Polys<scalar_t> polys(p, v);
      std::vector<scalar_t> buf(4 * r);
      for (int64_t b = s0; b < s1; ++b) scanRays(sc, b, o + b * r, polys, buf.data());
    });
  });
  return out;
}

void checkLayout(const at::Tensor& obstacles, const at::Tensor& counts, int64_t s,
                 at::ScalarType dtype) {
  TORCH_CHECK(obstacles.dim() == 4, "obstacles must be [S, P, V, 2]");
  crowdrl::checkTensor(obstacles, "obstacles", {s, obstacles.size(1), obstacles.size(2), 2},
                       dtype);
  crowdrl::checkTensor(counts, "obstacle_vertices", {s, obstacles.size(1)}, at::kLong);
}

at::Tensor lineOfSight(const at::Tensor& origin, const at::Tensor& targets,
                       const at::Tensor& obstacles, const at::Tensor& counts) {
  TORCH_CHECK(origin.dim() == 2 && targets.dim() == 3, "origin [S,2], targets [S,N,2] required");
  const int64_t s = origin.size(0), n = targets.size(1);
  const auto dtype = origin.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "float32 or float64 required");
  crowdrl::checkTensor(origin, "origin", {s, 2}, dtype);
  crowdrl::checkTensor(targets, "targets", {s, n, 2}, dtype);
  checkLayout(obstacles, counts, s, dtype);
  const int64_t p = obstacles.size(1), v = obstacles.size(2);
  at::Tensor out = at::empty({s, n}, origin.options().dtype(at::kBool));
  const int64_t grain = std::max<int64_t>(1, 200000 / std::max<int64_t>(1, n * p * v));
  AT_DISPATCH_FLOATING_TYPES(dtype, "line_of_sight", [&] {
    const scalar_t* o = origin.const_data_ptr<scalar_t>();
    const scalar_t* tg = targets.const_data_ptr<scalar_t>();
    const scalar_t* vs = obstacles.const_data_ptr<scalar_t>();
    const int64_t* cs = counts.const_data_ptr<int64_t>();
    bool* res = out.mutable_data_ptr<bool>();
    at::parallel_for(0, s, grain, [&](int64_t s0, int64_t s1) {
      Polys<scalar_t> polys(p, v);
      for (int64_t b = s0; b < s1; ++b) {
        const scalar_t ox = o[2 * b], oy = o[2 * b + 1];
        polys.gather(vs + 2 * v * p * b, cs + p * b, p, v, true);
        for (int64_t j = 0; j < n; ++j) {
          const scalar_t rx = tg[2 * (b * n + j)] - ox, ry = tg[2 * (b * n + j) + 1] - oy;
          bool clear = true;
          for (int64_t q = 0; q < polys.q && clear; ++q) {
            const scalar_t* c = polys.circles.data() + 3 * q;
            if (!nearSegment(rx, ry, c[0] - ox, c[1] - oy, c[2])) continue;
            for (int64_t e = polys.first[q]; e < polys.first[q + 1] && clear; ++e) {
              const scalar_t* ed = polys.edges.data() + 4 * e;
              scalar_t tn, denom;
              clear = !crosses(rx, ry, ed[2], ed[3], ed[0] - ox, ed[1] - oy, tn, denom);
            }
          }
          res[b * n + j] = clear;
        }
      }
    });
  });
  return out;
}

at::Tensor pointDistance(const at::Tensor& points, const at::Tensor& obstacles,
                         const at::Tensor& counts) {
  TORCH_CHECK(points.dim() == 3, "points must be [S, M, 2]");
  const int64_t s = points.size(0), m = points.size(1);
  const auto dtype = points.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "float32 or float64 required");
  crowdrl::checkTensor(points, "points", {s, m, 2}, dtype);
  checkLayout(obstacles, counts, s, dtype);
  const int64_t p = obstacles.size(1), v = obstacles.size(2);
  at::Tensor out = at::empty({s, m}, points.options());
  const int64_t grain = std::max<int64_t>(1, 200000 / std::max<int64_t>(1, m * p * v));
  AT_DISPATCH_FLOATING_TYPES(dtype, "point_distance", [&] {
    const scalar_t* pt = points.const_data_ptr<scalar_t>();
    const scalar_t* vs = obstacles.const_data_ptr<scalar_t>();
    const int64_t* cs = counts.const_data_ptr<int64_t>();
    scalar_t* res = out.mutable_data_ptr<scalar_t>();
    at::parallel_for(0, s, grain, [&](int64_t s0, int64_t s1) {
      for (int64_t b = s0; b < s1; ++b) {
        for (int64_t j = 0; j < m; ++j) {
          const scalar_t px = pt[2 * (b * m + j)], py = pt[2 * (b * m + j) + 1];
          scalar_t best = std::numeric_limits<scalar_t>::infinity();
          for (int64_t q = 0; q < p && best > scalar_t(0); ++q) {
            const int64_t nv = cs[b * p + q];
            const scalar_t* vt = vs + 2 * v * (b * p + q);
            if (inside(px, py, vt, nv)) {
              best = scalar_t(0);
              break;
            }
            const int64_t edges = nv == 2 ? 1 : (nv >= 3 ? nv : 0);
            for (int64_t e = 0; e < edges; ++e) {  // the torch code's projection
              const int64_t f = e + 1 < nv ? e + 1 : 0;
              const scalar_t ax = vt[2 * e], ay = vt[2 * e + 1];
              const scalar_t ex = vt[2 * f] - ax, ey = vt[2 * f + 1] - ay;
              const scalar_t len = std::max(ex * ex + ey * ey,
                                            std::numeric_limits<scalar_t>::min());
              const scalar_t t = std::min(std::max(((px - ax) * ex + (py - ay) * ey) / len,
                                                   scalar_t(0)), scalar_t(1));
              const scalar_t dx = px - (ax + t * ex), dy = py - (ay + t * ey);
              best = std::min(best, std::sqrt(dx * dx + dy * dy));
            }
          }
          res[b * m + j] = best;
        }
      }
    });
  });
  return out;
}

}  // namespace

TORCH_LIBRARY(crowdrl_lidar, m) {
  m.def(
      "lidar_scan(Tensor origin, Tensor dirs, Tensor obstacles, Tensor obstacle_vertices, "
      "Tensor human_pos, Tensor human_radius, Tensor human_mask, float max_range) -> Tensor");
  m.def("line_of_sight(Tensor origin, Tensor targets, Tensor obstacles, "
        "Tensor obstacle_vertices) -> Tensor");
  m.def("point_distance(Tensor points, Tensor obstacles, Tensor obstacle_vertices) -> Tensor");
}

TORCH_LIBRARY_IMPL(crowdrl_lidar, CPU, m) {
  m.impl("lidar_scan", &lidarScan);
  m.impl("line_of_sight", &lineOfSight);
  m.impl("point_distance", &pointDistance);
}
