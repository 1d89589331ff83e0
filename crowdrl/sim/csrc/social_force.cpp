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

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <bit>
#include <vector>

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define SF_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define SF_CLONES
#endif

namespace {

// exp(x) without a libm call, so the pair loop vectorises: x = k ln2 + r (Cody-Waite), a
// Taylor polynomial for e^r on |r| <= ln2 / 2, then the exponent bits. Within ~2 ulp of std::exp
// for the arguments met here (x <= 1: the exponent (r_i + r_j - d) / B is at most ~1 / B).
inline float expApprox(float x) {
  x = x < -87.0f ? -87.0f : (x > 88.0f ? 88.0f : x);
  const float kf = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;  // round to nearest
  const float r = (x - kf * 0.693145751953125f) - kf * 1.428606765330187e-06f;
  float p = 1.0f / 5040.0f;
  p = p * r + 1.0f / 720.0f;
  p = p * r + 1.0f / 120.0f;
  p = p * r + 1.0f / 24.0f;
  p = p * r + 1.0f / 6.0f;
  p = p * r + 0.5f;
  p = p * r + 1.0f;
  p = p * r + 1.0f;
  return p * std::bit_cast<float>(static_cast<uint32_t>(static_cast<int32_t>(kf) + 127) << 23);
}

inline double expApprox(double x) {
  x = x < -708.0 ? -708.0 : (x > 709.0 ? 709.0 : x);
  const double kf = (x * 1.4426950408889634 + 6755399441055744.0) - 6755399441055744.0;
  const double r = (x - kf * 0.6931471803691238) - kf * 1.9082149292705877e-10;
  double p = 1.0 / 6227020800.0;  // 1/13!, then Horner down to 1/0!
  p = p * r + 1.0 / 479001600.0;
  p = p * r + 1.0 / 39916800.0;
  p = p * r + 1.0 / 3628800.0;
  p = p * r + 1.0 / 362880.0;
  p = p * r + 1.0 / 40320.0;
  p = p * r + 1.0 / 5040.0;
  p = p * r + 1.0 / 720.0;
  p = p * r + 1.0 / 120.0;
  p = p * r + 1.0 / 24.0;
  p = p * r + 1.0 / 6.0;
  p = p * r + 0.5;
  p = p * r + 1.0;
  p = p * r + 1.0;
  return p * std::bit_cast<double>(static_cast<uint64_t>(static_cast<int64_t>(kf) + 1023) << 52);
}

// w_j = A exp((ra + r_j - d_j) / B) / max(d_j, 1e-12) and the offsets (dx_j, dy_j) for m
// partners: no branches and no calls, so the loop vectorises (the masks enter as 0/1 weights).
template <typename T>
inline void pairWeights(T px, T py, T ra, const T* pos, const T* radius, const T* keep, int64_t m,
                        T A, T B, T* w, T* dxs, T* dys) {
  for (int64_t j = 0; j < m; ++j) {
    const T dx = px - pos[2 * j], dy = py - pos[2 * j + 1];
    const T d = std::sqrt(dx * dx + dy * dy);
    const T dc = d > T(1e-12) ? d : T(1e-12);
    w[j] = keep[j] * (expApprox((ra + radius[j] - d) / B) * (A / dc));
    dxs[j] = dx;
    dys[j] = dy;
  }
}

template <typename T>
inline void solveImpl(const T* pos, const T* vel, const T* goal, const T* radius,
                      const T* v_pref, const bool* mask, const bool* active, T A, T B, T KI,
                      T dt, T* out, int64_t s0, int64_t s1, int64_t n) {
  const T tiny = T(1e-12);
  std::vector<T> fx(n), fy(n), keep(n), w(n), dxs(n), dys(n);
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
                  keep.data() + i + 1, m, A, B, w.data(), dxs.data(), dys.data());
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
