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

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

namespace {

template <typename T>
void solve(const T* pos, const T* vel, const T* goal, const T* radius, const T* v_pref,
           const bool* mask, const bool* active, T A, T B, T KI, T dt, T* out, int64_t s0,
           int64_t s1, int64_t n) {
  const T tiny = T(1e-12);
  std::vector<T> fx(n), fy(n);
  for (int64_t s = s0; s < s1; ++s) {
    const int64_t o = s * n;
    std::fill(fx.begin(), fx.end(), T(0));
    std::fill(fy.begin(), fy.end(), T(0));
    // repulsion: w_ij = A exp((r_i + r_j - d_ij) / B) / d_ij is symmetric, so each pair once
    for (int64_t i = 0; i < n; ++i) {
      const int64_t a = o + i;
      if (!mask[a]) continue;
      const T px = pos[2 * a], py = pos[2 * a + 1], ra = radius[a];
      for (int64_t j = i + 1; j < n; ++j) {
        const int64_t b = o + j;
        if (!mask[b]) continue;
        const T dx = px - pos[2 * b], dy = py - pos[2 * b + 1];
        const T d = std::sqrt(dx * dx + dy * dy);
        const T w = std::exp((ra + radius[b] - d) / B) * (A / std::max(d, tiny));
        fx[i] += w * dx;
        fy[i] += w * dy;
        fx[j] -= w * dx;
        fy[j] -= w * dy;
      }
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

at::Tensor socialForceVelocities(const at::Tensor& pos, const at::Tensor& vel,
                                 const at::Tensor& goal, const at::Tensor& radius,
                                 const at::Tensor& v_pref, const at::Tensor& mask,
                                 const at::Tensor& active, double A, double B, double KI,
                                 double dt) {
  TORCH_CHECK(pos.dim() == 3 && pos.size(2) == 2, "pos must be [S, N, 2]");
  TORCH_CHECK(pos.is_contiguous() && vel.is_contiguous() && goal.is_contiguous() &&
                  radius.is_contiguous() && v_pref.is_contiguous() && mask.is_contiguous() &&
                  active.is_contiguous(),
              "inputs must be contiguous");
  TORCH_CHECK(mask.scalar_type() == at::kBool && active.scalar_type() == at::kBool,
              "mask and active must be bool");
  const int64_t S = pos.size(0), n = pos.size(1);
  for (const at::Tensor* t : {&vel, &goal}) TORCH_CHECK(t->sizes() == pos.sizes(), "shape mismatch");
  for (const at::Tensor* t : {&radius, &v_pref, &mask, &active})
    TORCH_CHECK(t->dim() == 2 && t->size(0) == S && t->size(1) == n, "shape mismatch");
  at::Tensor out = at::empty_like(pos);
  const int64_t grain = std::max<int64_t>(1, 4096 / std::max<int64_t>(1, n * n));
  AT_DISPATCH_FLOATING_TYPES(pos.scalar_type(), "social_force_velocities", [&] {
    for (const at::Tensor* t : {&vel, &goal, &radius, &v_pref})
      TORCH_CHECK(t->scalar_type() == pos.scalar_type(), "all float inputs need one dtype");
    at::parallel_for(0, S, grain, [&](int64_t s0, int64_t s1) {
      solve<scalar_t>(pos.data_ptr<scalar_t>(), vel.data_ptr<scalar_t>(),
                      goal.data_ptr<scalar_t>(), radius.data_ptr<scalar_t>(),
                      v_pref.data_ptr<scalar_t>(), mask.data_ptr<bool>(), active.data_ptr<bool>(),
                      scalar_t(A), scalar_t(B), scalar_t(KI), scalar_t(dt),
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
