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

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty_like.h>
#include <torch/library.h>

#include "../../csrc/tensor_checks.h"
#include "../../csrc/vec_math.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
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

template <typename T>
inline void solveImpl(const T* pos, const T* vel, const T* goal, const T* radius,
                      const T* v_pref, const bool* mask, const bool* active, T A, T B, T KI,
                      T dt, T* out, int64_t s0, int64_t s1, int64_t n) {
  const T tiny = T(1e-12);
  std::vector<T> fx(n), fy(n), keep(n), dxs(n), dys(n);
  std::vector<T> w(n + VT<T>::W), scale(n + VT<T>::W);  // whole vectors for vexp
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
                     float KI, float dt, float* out, int64_t s0, int64_t s1, int64_t n) {
  solveImpl(pos, vel, goal, radius, v_pref, mask, active, A, B, KI, dt, out, s0, s1, n);
}

SF_CLONES void solve(const double* pos, const double* vel, const double* goal,
                     const double* radius, const double* v_pref, const bool* mask,
                     const bool* active, double A, double B, double KI, double dt, double* out,
                     int64_t s0, int64_t s1, int64_t n) {
  solveImpl(pos, vel, goal, radius, v_pref, mask, active, A, B, KI, dt, out, s0, s1, n);
}

at::Tensor socialForceVelocities(const at::Tensor& pos, const at::Tensor& vel,
                                 const at::Tensor& goal, const at::Tensor& radius,
                                 const at::Tensor& v_pref, const at::Tensor& mask,
                                 const at::Tensor& active, double A, double B, double KI,
                                 double dt) {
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
  at::Tensor out = at::empty_like(pos);
  const int64_t grain = std::max<int64_t>(1, 4096 / std::max<int64_t>(1, n * n));
  AT_DISPATCH_FLOATING_TYPES(dtype, "social_force_velocities", [&] {
    at::parallel_for(0, S, grain, [&](int64_t s0, int64_t s1) {
      solve(pos.data_ptr<scalar_t>(), vel.data_ptr<scalar_t>(), goal.data_ptr<scalar_t>(),
            radius.data_ptr<scalar_t>(), v_pref.data_ptr<scalar_t>(), mask.data_ptr<bool>(),
            active.data_ptr<bool>(), scalar_t(A), scalar_t(B), scalar_t(KI), scalar_t(dt),
            out.data_ptr<scalar_t>(), s0, s1, n);
    });
  });
  return out;
}

}  // namespace

TORCH_LIBRARY(crowdrl_sf, m) {
  m.def(
      "social_force_velocities(Tensor pos, Tensor vel, Tensor goal, Tensor radius, "
      "Tensor v_pref, Tensor mask, Tensor active, float A, float B, float KI, float dt) -> Tensor");
}

TORCH_LIBRARY_IMPL(crowdrl_sf, CPU, m) {
  m.impl("social_force_velocities", &socialForceVelocities);
}
