// The recurrence of a one-layer GRU with per-step hidden-state resets (crowdrl.policies.common.
// ResetGRU), forward and backward, on the CPU.
//
// The input projection gi = x W_ih^T + b_ih of every step is one matrix product done by torch
// beforehand; this kernel steps the rest: for t = 0 .. T-1, with hp = keep[t] * h (the reset),
//   gh = hp W_hh^T + b_hh;  r = sigmoid(gi_r + gh_r);  z = sigmoid(gi_z + gh_z);
//   n = tanh(gi_n + r * gh_n);  h = (1 - z) * n + z * hp
// (nn.GRU's gate order r, z, n). The per-step products call ATen's addmm / mm (MKL); the gates
// run in one vectorised pass per step (vsigmoid / vtanh from crowdrl/csrc/vec_math.h, ~1 ulp).
// torch steps the same recurrence with ~15 autograd ops per step; here it is 1 (forward) or 1
// (backward) matrix product plus one pass over the gates per step. Same function as
// torch.gru_cell; float rounding differs, not bit for bit. Rows are independent in the gate
// passes (split over threads), so the result does not depend on the thread count beyond what
// the matrix products do.
//
// Shapes: rows are (m, s) pairs, B = M * S (S = extra per-row dims flattened, e.g. humans).
// op crowdrl_gru::forward(gi [M,T,S,3H], h0 [M,S,H], keep [M,T], w_hh [3H,H], b_hh [3H], save)
//     -> (hs [M,T,S,H], gates [M,T,S,4H] = (r, z, n, gh_n) if save else empty)
// op crowdrl_gru::backward(grad_hs [M,T,S,H], h0, keep, hs, gates, w_hh)
//     -> (grad_gi [M,T,S,3H], grad_gh [M,T,S,3H], grad_h0 [M,S,H], hp [M,T,S,H])
// grad_gh is the gradient of gh = hp W_hh^T + b_hh at every step and hp the masked previous
// states the backward builds anyway, from which the caller gets W_hh's and b_hh's gradients in
// one product each. T = float32 or float64.

#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/addmm.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/mm.h>
#include <torch/library.h>

#include "../../csrc/tensor_checks.h"
#include "../../csrc/vec_math.h"

#include <cmath>
#include <cstdint>
#include <tuple>

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define GRU_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define GRU_CLONES
#endif

namespace {

using namespace crowdrl::vec;  // VT, vload, vstore, vsplat, vsigmoid, vtanh

constexpr int64_t kGrain = 32;  // rows per parallel chunk of a gate pass

template <typename T>
T sigmoid1(T x) {
  return T(1) / (T(1) + std::exp(-x));
}

// One row's gates: gi, gh [3H] -> h [H] (from hp [H]); (r, z, n, gh_n) into g [4H] if non-null.
template <typename T>
GRU_CLONES void gateForward(const T* gi, const T* gh, const T* hp, T* h, T* g, int64_t H) {
  using V = typename VT<T>::V;
  constexpr int W = VT<T>::W;
  int64_t j = 0;
  for (; j + W <= H; j += W) {
    V r = vsigmoid(vload(gi + j) + vload(gh + j));
    V z = vsigmoid(vload(gi + H + j) + vload(gh + H + j));
    V ghn = vload(gh + 2 * H + j);
    V n = vtanh(vload(gi + 2 * H + j) + r * ghn);
    vstore(h + j, n + z * (vload(hp + j) - n));
    if (g) {
      vstore(g + j, r);
      vstore(g + H + j, z);
      vstore(g + 2 * H + j, n);
      vstore(g + 3 * H + j, ghn);
    }
  }
  for (; j < H; ++j) {
    T r = sigmoid1(gi[j] + gh[j]);
    T z = sigmoid1(gi[H + j] + gh[H + j]);
    T ghn = gh[2 * H + j];
    T n = std::tanh(gi[2 * H + j] + r * ghn);
    h[j] = n + z * (hp[j] - n);
    if (g) {
      g[j] = r;
      g[H + j] = z;
      g[2 * H + j] = n;
      g[3 * H + j] = ghn;
    }
  }
}

// One row's backward through the gates: dh [H] (total gradient of h), hp [H], g [4H] ->
// dgi [3H], dgh [3H], and dhp = dh * z (the direct path; the W_hh path is added by the caller).
template <typename T>
GRU_CLONES void gateBackward(const T* dh, const T* hp, const T* g, T* dgi, T* dgh, T* dhp,
                             int64_t H) {
  using V = typename VT<T>::V;
  constexpr int W = VT<T>::W;
  int64_t j = 0;
  const V one = vsplat(T(1));
  for (; j + W <= H; j += W) {
    V r = vload(g + j), z = vload(g + H + j), n = vload(g + 2 * H + j);
    V ghn = vload(g + 3 * H + j), d = vload(dh + j);
    V dan = d * (one - z) * (one - n * n);
    V dar = dan * ghn * r * (one - r);
    V daz = d * (vload(hp + j) - n) * z * (one - z);
    vstore(dgi + j, dar);
    vstore(dgi + H + j, daz);
    vstore(dgi + 2 * H + j, dan);
    vstore(dgh + j, dar);
    vstore(dgh + H + j, daz);
    vstore(dgh + 2 * H + j, dan * r);
    vstore(dhp + j, d * z);
  }
  for (; j < H; ++j) {
    T r = g[j], z = g[H + j], n = g[2 * H + j], ghn = g[3 * H + j], d = dh[j];
    T dan = d * (1 - z) * (1 - n * n);
    T dar = dan * ghn * r * (1 - r);
    T daz = d * (hp[j] - n) * z * (1 - z);
    dgi[j] = dar;
    dgi[H + j] = daz;
    dgi[2 * H + j] = dan;
    dgh[j] = dar;
    dgh[H + j] = daz;
    dgh[2 * H + j] = dan * r;
    dhp[j] = d * z;
  }
}

struct Dims {
  int64_t M, T, S, H;
  int64_t row(int64_t m, int64_t t, int64_t s) const { return (m * T + t) * S + s; }
};

Dims checkArgs(const at::Tensor& gi, const at::Tensor& h0, const at::Tensor& keep,
               const at::Tensor& w) {
  TORCH_CHECK(gi.dim() == 4 && gi.size(3) % 3 == 0, "gi must be [M, T, S, 3H], got ",
              gi.sizes());
  const auto dtype = gi.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "gi must be float32 or float64");
  Dims d{gi.size(0), gi.size(1), gi.size(2), gi.size(3) / 3};
  crowdrl::checkTensor(gi, "gi", gi.sizes(), dtype);
  crowdrl::checkTensor(h0, "h0", {d.M, d.S, d.H}, dtype);
  crowdrl::checkTensor(keep, "keep", {d.M, d.T}, dtype);
  crowdrl::checkTensor(w, "w_hh", {3 * d.H, d.H}, dtype);
  return d;
}

// hp = keep[m, t] * (t > 0 ? hs[m, t-1] : h0[m]) for every row: into hp [B, H] (``full``
// false) or into step t's rows of hp [M, T, S, H] (``full`` true)
template <typename T>
void resetRows(const Dims& d, int64_t t, const T* h0, const T* hs, const T* keep, T* hp,
               bool full) {
  for (int64_t m = 0; m < d.M; ++m) {
    const T k = keep[m * d.T + t];
    const T* src = t > 0 ? hs + d.row(m, t - 1, 0) * d.H : h0 + m * d.S * d.H;
    T* dst = hp + (full ? d.row(m, t, 0) : m * d.S) * d.H;
    for (int64_t i = 0; i < d.S * d.H; ++i) dst[i] = k * src[i];
  }
}

template <typename T>
void runForward(const Dims& d, const at::Tensor& gi, const at::Tensor& h0,
                const at::Tensor& keep, const at::Tensor& w, const at::Tensor& b,
                at::Tensor& hs, at::Tensor& gates, bool save) {
  const int64_t B = d.M * d.S, H = d.H;
  at::Tensor hp = at::empty({B, H}, gi.options());
  at::Tensor gh = at::empty({B, 3 * H}, gi.options());
  const at::Tensor wt = w.t();
  const T* gip = gi.const_data_ptr<T>();
  T* hsp = hs.mutable_data_ptr<T>();
  T* gp = save ? gates.mutable_data_ptr<T>() : nullptr;
  for (int64_t t = 0; t < d.T; ++t) {
    resetRows<T>(d, t, h0.const_data_ptr<T>(), hsp, keep.const_data_ptr<T>(),
                 hp.mutable_data_ptr<T>(), false);
    at::addmm_out(gh, b, hp, wt);
    const T* hpp = hp.const_data_ptr<T>();
    const T* ghp = gh.const_data_ptr<T>();
    at::parallel_for(0, B, kGrain, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) {
        const int64_t r = d.row(i / d.S, t, i % d.S);
        gateForward<T>(gip + r * 3 * H, ghp + i * 3 * H, hpp + i * H, hsp + r * H,
                       gp ? gp + r * 4 * H : nullptr, H);
      }
    });
  }
}

template <typename T>
void runBackward(const Dims& d, const at::Tensor& ghs, const at::Tensor& h0,
                 const at::Tensor& keep, const at::Tensor& hs, const at::Tensor& gates,
                 const at::Tensor& w, at::Tensor& dgi, at::Tensor& dgh, at::Tensor& dh0,
                 at::Tensor& hp) {
  const int64_t B = d.M * d.S, H = d.H;
  auto opts = ghs.options();
  at::Tensor dh = at::empty({B, H}, opts);  // total gradient of this step's h
  at::Tensor dhp = at::empty({B, H}, opts);  // gradient of hp through the gates' direct path
  at::Tensor dghStep = at::empty({B, 3 * H}, opts);
  at::Tensor viaW = at::empty({B, H}, opts);  // dgh W_hh: gradient of hp through gh
  T* carry = dh0.mutable_data_ptr<T>();  // gradient of the previous step's h, [B, H]
  std::fill(carry, carry + B * H, T(0));
  const T* ghsp = ghs.const_data_ptr<T>();
  const T* gp = gates.const_data_ptr<T>();
  const T* kp = keep.const_data_ptr<T>();
  T* dgip = dgi.mutable_data_ptr<T>();
  T* dghp = dgh.mutable_data_ptr<T>();
  for (int64_t t = d.T - 1; t >= 0; --t) {
    resetRows<T>(d, t, h0.const_data_ptr<T>(), hs.const_data_ptr<T>(), kp,
                 hp.mutable_data_ptr<T>(), true);
    const T* hpp = hp.const_data_ptr<T>();
    T* dhp_ = dh.mutable_data_ptr<T>();
    T* dps = dhp.mutable_data_ptr<T>();
    T* dgs = dghStep.mutable_data_ptr<T>();
    at::parallel_for(0, B, kGrain, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) {
        const int64_t r = d.row(i / d.S, t, i % d.S);
        T* dhi = dhp_ + i * H;
        for (int64_t j = 0; j < H; ++j) dhi[j] = ghsp[r * H + j] + carry[i * H + j];
        gateBackward<T>(dhi, hpp + r * H, gp + r * 4 * H, dgip + r * 3 * H, dgs + i * 3 * H,
                        dps + i * H, H);
        std::copy(dgs + i * 3 * H, dgs + (i + 1) * 3 * H, dghp + r * 3 * H);
      }
    });
    at::mm_out(viaW, dghStep, w);
    const T* vw = viaW.const_data_ptr<T>();
    for (int64_t i = 0; i < B; ++i) {
      const T k = kp[(i / d.S) * d.T + t];
      for (int64_t j = 0; j < H; ++j) carry[i * H + j] = k * (dps[i * H + j] + vw[i * H + j]);
    }
  }
}

std::tuple<at::Tensor, at::Tensor> gruForward(const at::Tensor& gi, const at::Tensor& h0,
                                              const at::Tensor& keep, const at::Tensor& w,
                                              const at::Tensor& b, bool save) {
  const Dims d = checkArgs(gi, h0, keep, w);
  crowdrl::checkTensor(b, "b_hh", {3 * d.H}, gi.scalar_type());
  at::Tensor hs = at::empty({d.M, d.T, d.S, d.H}, gi.options());
  at::Tensor gates = at::empty({save ? d.M : 0, d.T, d.S, 4 * d.H}, gi.options());
  if (d.M * d.T * d.S == 0) return {hs, gates};
  if (gi.scalar_type() == at::kFloat) {
    runForward<float>(d, gi, h0, keep, w, b, hs, gates, save);
  } else {
    runForward<double>(d, gi, h0, keep, w, b, hs, gates, save);
  }
  return {hs, gates};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> gruBackward(
    const at::Tensor& ghs, const at::Tensor& h0, const at::Tensor& keep, const at::Tensor& hs,
    const at::Tensor& gates, const at::Tensor& w) {
  TORCH_CHECK(gates.dim() == 4, "gates must be [M, T, S, 4H]");
  const Dims d{gates.size(0), gates.size(1), gates.size(2), gates.size(3) / 4};
  const auto dtype = gates.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "gates must be float32 or float64");
  crowdrl::checkTensor(gates, "gates", {d.M, d.T, d.S, 4 * d.H}, dtype);
  crowdrl::checkTensor(ghs, "grad_hs", {d.M, d.T, d.S, d.H}, dtype);
  crowdrl::checkTensor(hs, "hs", {d.M, d.T, d.S, d.H}, dtype);
  crowdrl::checkTensor(h0, "h0", {d.M, d.S, d.H}, dtype);
  crowdrl::checkTensor(keep, "keep", {d.M, d.T}, dtype);
  crowdrl::checkTensor(w, "w_hh", {3 * d.H, d.H}, dtype);
  at::Tensor dgi = at::empty({d.M, d.T, d.S, 3 * d.H}, gates.options());
  at::Tensor dgh = at::empty({d.M, d.T, d.S, 3 * d.H}, gates.options());
  at::Tensor dh0 = at::empty({d.M, d.S, d.H}, gates.options());
  at::Tensor hp = at::empty({d.M, d.T, d.S, d.H}, gates.options());
  if (d.M * d.S == 0 || d.T == 0) {
    dh0.zero_();
    return {dgi, dgh, dh0, hp};
  }
  if (dtype == at::kFloat) {
    runBackward<float>(d, ghs, h0, keep, hs, gates, w, dgi, dgh, dh0, hp);
  } else {
    runBackward<double>(d, ghs, h0, keep, hs, gates, w, dgi, dgh, dh0, hp);
  }
  return {dgi, dgh, dh0, hp};
}

}  // namespace

TORCH_LIBRARY(crowdrl_gru, m) {
  m.def("forward(Tensor gi, Tensor h0, Tensor keep, Tensor w_hh, Tensor b_hh, bool save) -> "
        "(Tensor, Tensor)");
  m.def("backward(Tensor grad_hs, Tensor h0, Tensor keep, Tensor hs, Tensor gates, "
        "Tensor w_hh) -> (Tensor, Tensor, Tensor, Tensor)");
}

TORCH_LIBRARY_IMPL(crowdrl_gru, CPU, m) {
  m.impl("forward", &gruForward);
  m.impl("backward", &gruBackward);
}
