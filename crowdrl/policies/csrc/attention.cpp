// Ragged multi-head attention on the CPU (HH Attn's human-human attention, packed rows).
//
// Each of P positions (an env step of a sequence) holds n_p >= 0 consecutive rows of a packed
// [R, 3, h, d] (q, k, v) tensor, offsets[p] .. offsets[p + 1]; the rows of a position attend to
// each other only: z_a = sum_b softmax_b(scale * q_a . k_b) v_b, per head. This is the padded
// masked attention of crowdrl/policies/attention.py evaluated at the valid rows only (the padded
// keys get softmax weight exactly 0 there, the padded queries' outputs are discarded), so it does
// n_p^2 instead of N^2 score entries per head: ~10x less work at the cpu preset's crowd (5.5 of
// 20 humans detected on average). Same function; float rounding differs from the batched-GEMM
// version (~1e-7 relative in float32), not bit for bit.
//
// Positions are independent and each one is computed by one thread in a fixed order, so the
// results do not depend on the thread count.
//
// op crowdrl_attn::forward(qkv [R,3,h,d] T, offsets [P+1] int64, scale, save_weights)
//     -> (z [R,h,d] T, weights [h * sum_p n_p^2] T (empty unless save_weights))
// op crowdrl_attn::backward(qkv, offsets, weights, grad_z [R,h,d] T, scale) -> grad_qkv [R,3,h,d]
// The saved softmax weights of position p, head j: an n_p x n_p row-major block at
// h * sum_{q<p} n_q^2 + j * n_p^2. T = float32 or float64.

#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include "../../csrc/tensor_checks.h"
#include "../../csrc/vec_math.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <tuple>
#include <type_traits>
#include <utility>
#include <vector>

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define ATTN_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define ATTN_CLONES
#endif
#define ATTN_INLINE inline __attribute__((always_inline))

namespace {

using namespace crowdrl::vec;  // VT, vload, vstore, vsplat

// v rotated by S lanes (lane i <- lane (i + S) mod W)
template <typename T, int S, size_t... k>
ATTN_INLINE typename VT<T>::V rotate(typename VT<T>::V v, std::index_sequence<k...>) {
  using E = std::conditional_t<sizeof(T) == 4, int32_t, int64_t>;
  const typename VT<T>::I m = {static_cast<E>((k + S) % VT<T>::W)...};
  return __builtin_shuffle(v, m);
}

// the sum of v's lanes by a tree of log2(W) rotate-and-add steps (a sequential lane sum is a
// chain of W dependent adds, the kernel's bottleneck when d = W)
template <typename T, int S = VT<T>::W / 2>
ATTN_INLINE T hsum(typename VT<T>::V v) {
  if constexpr (S == 0) {
    return v[0];
  } else {
    return hsum<T, S / 2>(v + rotate<T, S>(v, std::make_index_sequence<VT<T>::W>{}));
  }
}

// x . y over d entries (vector chunks, a lane tree, then the scalar tail)
template <typename T>
ATTN_INLINE T dot(const T* x, const T* y, int64_t d) {
  using V = typename VT<T>::V;
  constexpr int W = VT<T>::W;
  int64_t c = 0;
  T s = 0;
  if (d >= W) {
    V acc = vload(x) * vload(y);
    for (c = W; c + W <= d; c += W) acc += vload(x + c) * vload(y + c);
    s = hsum<T>(acc);
  }
  for (; c < d; ++c) s += x[c] * y[c];
  return s;
}

// out[c] = sum_i coef[i * cs] x[i * xs + c] for c < d: each W-lane chunk is accumulated in a
// register over the n terms and stored once (no load-add-store chain through memory)
template <typename T>
ATTN_INLINE void wsum(const T* coef, int64_t cs, const T* x, int64_t xs, int64_t n, int64_t d,
                      T* out) {
  using V = typename VT<T>::V;
  constexpr int W = VT<T>::W;
  int64_t c = 0;
  for (; c + W <= d; c += W) {
    V acc = vsplat(T(0));
    for (int64_t i = 0; i < n; ++i) acc += vsplat(coef[i * cs]) * vload(x + i * xs + c);
    vstore(out + c, acc);
  }
  for (; c < d; ++c) {
    T acc = 0;
    for (int64_t i = 0; i < n; ++i) acc += coef[i * cs] * x[i * xs + c];
    out[c] = acc;
  }
}

struct Shape {
  int64_t P, h, d;
  const int64_t* offsets;
  const int64_t* woff;  // start of each position's saved weights
};

// Forward of one position: rows qkv[0 .. n), outputs z[0 .. n), softmax weights into w
// (h blocks of n x n). Every output row of every head is written once.
template <typename T>
ATTN_CLONES void positionForward(const T* qkv, T* z, T* w, int64_t n, int64_t h, int64_t d,
                                 T scale) {
  const int64_t rs = 3 * h * d, zs = h * d;
  for (int64_t j = 0; j < h; ++j) {
    T* wj = w + j * n * n;
    const T* k0 = qkv + zs + j * d;
    const T* v0 = qkv + 2 * zs + j * d;
    for (int64_t a = 0; a < n; ++a) {
      const T* q = qkv + a * rs + j * d;
      T* wa = wj + a * n;
      T m = -std::numeric_limits<T>::infinity();
      for (int64_t b = 0; b < n; ++b) {
        wa[b] = scale * dot(q, k0 + b * rs, d);
        m = std::max(m, wa[b]);
      }
      T sum = 0;
      for (int64_t b = 0; b < n; ++b) sum += (wa[b] = std::exp(wa[b] - m));
      const T inv = T(1) / sum;
      for (int64_t b = 0; b < n; ++b) wa[b] *= inv;
      wsum(wa, 1, v0, rs, n, d, z + a * zs + j * d);  // z_a = sum_b w_ab v_b
    }
  }
}

// Backward of one position: g (rows [0 .. n) of grad_qkv) from grad_z gz and the weights w;
// ds is scratch of n x n. Every gradient row of every head is written once.
template <typename T>
ATTN_CLONES void positionBackward(const T* qkv, const T* w, const T* gz, T* g, T* ds,
                                  int64_t n, int64_t h, int64_t d, T scale) {
  const int64_t rs = 3 * h * d, zs = h * d;
  for (int64_t j = 0; j < h; ++j) {
    const T* wj = w + j * n * n;
    const T* q0 = qkv + j * d;
    const T* k0 = qkv + zs + j * d;
    const T* v0 = qkv + 2 * zs + j * d;
    const T* gz0 = gz + j * d;
    for (int64_t a = 0; a < n; ++a) {
      const T* gza = gz0 + a * zs;
      const T* wa = wj + a * n;
      T* dsa = ds + a * n;
      T rowsum = 0;
      for (int64_t b = 0; b < n; ++b) {
        dsa[b] = dot(gza, v0 + b * rs, d);  // dw_ab = dz_a . v_b
        rowsum += dsa[b] * wa[b];
      }
      for (int64_t b = 0; b < n; ++b) dsa[b] = wa[b] * (dsa[b] - rowsum) * scale;
    }
    for (int64_t b = 0; b < n; ++b) {
      wsum(wj + b, n, gz0, zs, n, d, g + b * rs + 2 * zs + j * d);  // dv_b = sum_a w_ab dz_a
      wsum(ds + b, n, q0, rs, n, d, g + b * rs + zs + j * d);  // dk_b = sum_a ds_ab q_a
      wsum(ds + b * n, 1, k0, rs, n, d, g + b * rs + j * d);  // dq_b = sum_a ds_ba k_a
    }
  }
}

constexpr int64_t kGrain = 64;  // positions per parallel chunk

// the weights' offsets and the most rows of a position (maxn), checking the row offsets, in
// one pass; returns the weights' total
int64_t weightOffsets(const at::Tensor& offsets, int64_t R, int64_t h,
                      std::vector<int64_t>& woff, int64_t& maxn) {
  const int64_t P = offsets.numel() - 1;
  const int64_t* o = offsets.const_data_ptr<int64_t>();
  TORCH_CHECK(o[0] == 0 && o[P] == R, "offsets must start at 0 and end at the row count ", R,
              " (got ", o[0], " and ", o[P], ")");
  woff.resize(P + 1);
  woff[0] = 0;
  maxn = 0;
  for (int64_t p = 0; p < P; ++p) {
    const int64_t n = o[p + 1] - o[p];
    TORCH_CHECK(n >= 0, "offsets must be nondecreasing (position ", p, ")");
    woff[p + 1] = woff[p] + h * n * n;
    maxn = std::max(maxn, n);
  }
  return woff[P];
}

void checkQkv(const at::Tensor& qkv, const at::Tensor& offsets) {
  TORCH_CHECK(qkv.dim() == 4 && qkv.size(1) == 3, "qkv must be [R, 3, h, d], got ",
              qkv.sizes());
  const auto dtype = qkv.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "qkv must be float32 or float64");
  crowdrl::checkTensor(qkv, "qkv", qkv.sizes(), dtype);
  TORCH_CHECK(offsets.dim() == 1 && offsets.numel() >= 1, "offsets must be [P + 1]");
  crowdrl::checkTensor(offsets, "offsets", offsets.sizes(), at::kLong);
}

template <typename T>
void runForward(const at::Tensor& qkv, const int64_t* o, const std::vector<int64_t>& woff,
                int64_t maxn, bool save, T scale, at::Tensor& z, at::Tensor& w) {
  const int64_t P = static_cast<int64_t>(woff.size()) - 1, h = qkv.size(2), d = qkv.size(3);
  const T* x = qkv.const_data_ptr<T>();
  T* zp = z.mutable_data_ptr<T>();
  T* wp = save ? w.mutable_data_ptr<T>() : nullptr;
  at::parallel_for(0, P, kGrain, [&](int64_t begin, int64_t end) {
    std::vector<T> scratch(save ? 0 : h * maxn * maxn);
    for (int64_t p = begin; p < end; ++p) {
      const int64_t n = o[p + 1] - o[p];
      if (n == 0) continue;
      positionForward<T>(x + o[p] * 3 * h * d, zp + o[p] * h * d,
                         save ? wp + woff[p] : scratch.data(), n, h, d, scale);
    }
  });
}

template <typename T>
void runBackward(const at::Tensor& qkv, const int64_t* o, const std::vector<int64_t>& woff,
                 int64_t maxn, const at::Tensor& w, const at::Tensor& gz, T scale,
                 at::Tensor& g) {
  const int64_t P = static_cast<int64_t>(woff.size()) - 1, h = qkv.size(2), d = qkv.size(3);
  const T* x = qkv.const_data_ptr<T>();
  const T* wp = w.const_data_ptr<T>();
  const T* gzp = gz.const_data_ptr<T>();
  T* gp = g.mutable_data_ptr<T>();
  at::parallel_for(0, P, kGrain, [&](int64_t begin, int64_t end) {
    std::vector<T> ds(maxn * maxn);
    for (int64_t p = begin; p < end; ++p) {
      const int64_t n = o[p + 1] - o[p];
      if (n == 0) continue;
      positionBackward<T>(x + o[p] * 3 * h * d, wp + woff[p], gzp + o[p] * h * d,
                          gp + o[p] * 3 * h * d, ds.data(), n, h, d, scale);
    }
  });
}

std::tuple<at::Tensor, at::Tensor> attnForward(const at::Tensor& qkv, const at::Tensor& offsets,
                                               double scale, bool save) {
  checkQkv(qkv, offsets);
  const int64_t R = qkv.size(0), h = qkv.size(2), d = qkv.size(3);
  std::vector<int64_t> woff;
  int64_t maxn;
  const int64_t total = weightOffsets(offsets, R, h, woff, maxn);
  const int64_t* o = offsets.const_data_ptr<int64_t>();
  at::Tensor z = at::empty({R, h, d}, qkv.options());
  at::Tensor w = at::empty({save ? total : 0}, qkv.options());
  if (qkv.scalar_type() == at::kFloat) {
    runForward<float>(qkv, o, woff, maxn, save, static_cast<float>(scale), z, w);
  } else {
    runForward<double>(qkv, o, woff, maxn, save, scale, z, w);
  }
  return {z, w};
}

at::Tensor attnBackward(const at::Tensor& qkv, const at::Tensor& offsets,
                        const at::Tensor& weights, const at::Tensor& gradZ, double scale) {
  checkQkv(qkv, offsets);
  const int64_t R = qkv.size(0), h = qkv.size(2), d = qkv.size(3);
  std::vector<int64_t> woff;
  int64_t maxn;
  const int64_t total = weightOffsets(offsets, R, h, woff, maxn);
  crowdrl::checkTensor(weights, "weights", {total}, qkv.scalar_type());
  crowdrl::checkTensor(gradZ, "grad_z", {R, h, d}, qkv.scalar_type());
  const int64_t* o = offsets.const_data_ptr<int64_t>();
  at::Tensor g = at::empty({R, 3, h, d}, qkv.options());
  if (qkv.scalar_type() == at::kFloat) {
    runBackward<float>(qkv, o, woff, maxn, weights, gradZ, static_cast<float>(scale), g);
  } else {
    runBackward<double>(qkv, o, woff, maxn, weights, gradZ, scale, g);
  }
  return g;
}

}  // namespace

TORCH_LIBRARY(crowdrl_attn, m) {
  m.def("forward(Tensor qkv, Tensor offsets, float scale, bool save_weights) -> (Tensor, Tensor)");
  m.def("backward(Tensor qkv, Tensor offsets, Tensor weights, Tensor grad_z, float scale) -> "
        "Tensor");
}

TORCH_LIBRARY_IMPL(crowdrl_attn, CPU, m) {
  m.impl("forward", &attnForward);
  m.impl("backward", &attnBackward);
}
