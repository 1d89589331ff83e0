// Native CPU inference of crowdrl.predict.gst.GST (eval mode, sampling=False, edge_heads=0,
// default attention mask att = rel_i rel_j): the whole forward pass of one scene in one call,
// parallel over scenes with at::parallel_for (it follows torch.set_num_threads).
//
// Same function as GST.forward (crowdrl/predict/gst.py, spec shared/reference/gst.md §2):
//  * observed steps: the spatial block runs on the pedestrians present at each step (rel > 0),
//    which is exact for att = rel_i rel_j: absent rows neither attend nor are attended. As in
//    the torch code, absent pedestrians still count in each softmax as zero keys (score 0) before
//    the multiplicative mask removes them, so the 1e-10 renormalisation term is the same.
//  * LSTM over all observed steps from h = c = 0 for the predicted pedestrians (pred_mask), with
//    zero input where rel = 0; decoding (mu fed back) with attention among the predicted ones.
//  * everyone else gets head_to_params(hidden2pos.bias) (the head of a zero LSTM state).
//
// Matrix products use weights pre-transposed to [K, O] (crowdrl/predict/gst_native.py) and
// register tiles of GCC vector-extension types (64 bytes), so every ISA clone vectorises; the
// per-scene function is compiled for x86-64-v4 / v3 / baseline with target_clones (dispatch at
// load time, so the cached build is not machine-specific). exp / sigmoid / tanh of the
// attention and the LSTM gates are vectorised polynomial versions (float: ~1 ulp, double:
// ~1e-16 relative).
//
// op crowdrl_gst::forward(disp [B,M,N,2] T, rel [B,M,N] bool, pred_mask [B,N] bool,
//     weights Tensor[] (T, order in gst_native.py), n_heads, n_layers, pred_len, ln_eps)
//     -> params [B,N,K,5] T; T = float32 or float64.

#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <torch/library.h>

#include "../../csrc/tensor_checks.h"
#include "../../csrc/vec_math.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define GST_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define GST_CLONES
#endif
#define GST_INLINE inline __attribute__((always_inline))

namespace {

using namespace crowdrl::vec;  // VT, vload, vstore, vsplat, vexp, vsigmoid, vtanh

// ---- weights -----------------------------------------------------------------------------

template <typename T>
struct Layer {
  const T *ln_a_w, *ln_a_b, *in_wt, *in_b, *out_wt, *out_b, *ln_b_w, *ln_b_b, *l1_wt, *l1_b,
      *l2_wt, *l2_b;
};

template <typename T>
struct Params {
  int64_t B, M, N, K, D, H, F, L, NL;
  T ln_eps;
  const T* disp;      // [B, M, N, 2]
  const bool* rel;    // [B, M, N]
  const bool* pm;     // [B, N]
  const T *emb_wt, *emb_b;  // [2, D], [D]
  std::vector<Layer<T>> layers;
  const T *wih_t, *whh_t, *lstm_b;  // [D, 4L], [L, 4L], [4L] (= b_ih + b_hh)
  const T *head_w, *head_b;         // [5, L], [5]
  T* out;                           // [B, N, K, 5]
};

// ---- kernels -----------------------------------------------------------------------------

// Y[r, o] = (acc ? Y[r, o] : 0) + (bias ? bias[o] : 0) + sum_k X[r, k] WT[k, o] (+ ReLU) for a
// tile of RB rows x NV vectors of outputs starting at column o0.
template <typename T, int RB, int NV>
GST_INLINE void gemmTile(const T* X, int64_t ldx, const T* WT, int64_t O, const T* bias, int64_t K,
                         T* Y, int64_t ldy, int64_t o0, bool acc, bool relu) {
  using V = typename VT<T>::V;
  constexpr int W = VT<T>::W;
  V a[RB][NV];
  for (int j = 0; j < NV; ++j) {
    V b = bias ? vload(bias + o0 + j * W) : vsplat<T>(0);
    for (int r = 0; r < RB; ++r) a[r][j] = acc ? vload(Y + r * ldy + o0 + j * W) + b : b;
  }
  for (int64_t k = 0; k < K; ++k) {
    V w[NV];
    for (int j = 0; j < NV; ++j) w[j] = vload(WT + k * O + o0 + j * W);
    for (int r = 0; r < RB; ++r) {
      const T x = X[r * ldx + k];
      for (int j = 0; j < NV; ++j) a[r][j] += x * w[j];
    }
  }
  for (int r = 0; r < RB; ++r) {
    for (int j = 0; j < NV; ++j) {
      V v = a[r][j];
      if (relu) v = v > 0 ? v : vsplat<T>(0);
      vstore(Y + r * ldy + o0 + j * W, v);
    }
  }
}

template <typename T, int RB>
GST_INLINE void gemmRows(const T* X, int64_t ldx, const T* WT, int64_t O, const T* bias, int64_t K,
                         T* Y, int64_t ldy, bool acc, bool relu) {
  constexpr int W = VT<T>::W;
  int64_t o0 = 0;
  for (; o0 + 2 * W <= O; o0 += 2 * W) gemmTile<T, RB, 2>(X, ldx, WT, O, bias, K, Y, ldy, o0, acc, relu);
  for (; o0 + W <= O; o0 += W) gemmTile<T, RB, 1>(X, ldx, WT, O, bias, K, Y, ldy, o0, acc, relu);
  for (; o0 < O; ++o0) {  // scalar tail (O not a multiple of the vector width)
    for (int r = 0; r < RB; ++r) {
      T s = (acc ? Y[r * ldy + o0] : T(0)) + (bias ? bias[o0] : T(0));
      for (int64_t k = 0; k < K; ++k) s += X[r * ldx + k] * WT[k * O + o0];
      Y[r * ldy + o0] = relu && s < 0 ? T(0) : s;
    }
  }
}

// Y [R, O] (row stride ldy) from X [R, K] (row stride ldx) and WT [K, O]: tiles of 6 rows
// (12 accumulators + 2 weight vectors + 1 broadcast fit AVX2's 16 registers), then 4, 2, 1.
// Every output sums over k in the same order whatever its tile, so the tiling is bit-neutral.
template <typename T>
GST_INLINE void gemm(const T* X, int64_t ldx, int64_t R, const T* WT, int64_t O, const T* bias,
                     int64_t K, T* Y, int64_t ldy, bool acc = false, bool relu = false) {
  int64_t r = 0;
  for (; r + 6 <= R; r += 6) gemmRows<T, 6>(X + r * ldx, ldx, WT, O, bias, K, Y + r * ldy, ldy, acc, relu);
  for (; r + 4 <= R; r += 4) gemmRows<T, 4>(X + r * ldx, ldx, WT, O, bias, K, Y + r * ldy, ldy, acc, relu);
  for (; r + 2 <= R; r += 2) gemmRows<T, 2>(X + r * ldx, ldx, WT, O, bias, K, Y + r * ldy, ldy, acc, relu);
  for (; r < R; ++r) gemmRows<T, 1>(X + r * ldx, ldx, WT, O, bias, K, Y + r * ldy, ldy, acc, relu);
}

template <typename T>
GST_INLINE T hsum(typename VT<T>::V v) {
  T s = 0;
  for (int i = 0; i < VT<T>::W; ++i) s += v[i];
  return s;
}

// y[r] = LayerNorm(x[r]) over D (biased variance, as torch), R rows of stride D.
template <typename T>
GST_INLINE void layerNorm(const T* x, int64_t R, int64_t D, const T* w, const T* b, T eps, T* y) {
  using V = typename VT<T>::V;
  constexpr int W = VT<T>::W;
  const int64_t DV = D / W * W;
  for (int64_t r = 0; r < R; ++r) {
    const T* xr = x + r * D;
    T* yr = y + r * D;
    V sv = vsplat<T>(0);
    for (int64_t d = 0; d < DV; d += W) sv += vload(xr + d);
    T mean = hsum<T>(sv);
    for (int64_t d = DV; d < D; ++d) mean += xr[d];
    mean /= T(D);
    V qv = vsplat<T>(0);
    for (int64_t d = 0; d < DV; d += W) {
      V e = vload(xr + d) - mean;
      qv += e * e;
    }
    T var = hsum<T>(qv);
    for (int64_t d = DV; d < D; ++d) var += (xr[d] - mean) * (xr[d] - mean);
    var /= T(D);
    const T inv = T(1) / std::sqrt(var + eps);
    for (int64_t d = 0; d < D; ++d) yr[d] = (xr[d] - mean) * inv * w[d] + b[d];
  }
}

template <typename T>
struct Workspace {
  std::vector<T> v, x, h, t, qkv, ff, qT, sc, oT, den, pre, hs, cs, gates, raw;
  std::vector<int64_t> rowOf, start;
  std::vector<int64_t> pedOf;
  Workspace(const Params<T>& p) {
    constexpr int W = VT<T>::W;
    const int64_t R = p.M * p.N;  // most rows of one spatial call
    const int64_t NP = (p.N + W - 1) / W * W;
    v.resize(R * 2);
    x.resize(R * p.D);
    h.resize(R * p.D);
    t.resize(R * p.D);
    qkv.resize(R * 3 * p.D);
    ff.resize(R * p.F);
    qT.resize(p.D * NP);
    sc.resize(p.N * NP);
    oT.resize(p.D * NP);
    den.resize(NP);
    pre.resize(R * 4 * p.L);
    hs.resize(p.N * p.L);
    cs.resize(p.N * p.L);
    gates.resize(p.N * 4 * p.L);
    raw.resize(p.N * p.K * 5);
    rowOf.resize(R);
    start.resize(p.M + 1);
    pedOf.resize(p.N);
  }
};

// Masked self-attention of the rows [s0, s0 + n) of qkv (all valid, all attending each other)
// with nAbs absent pedestrians counted as zero keys -> out rows [s0, s0 + n) (stride D).
// Vectorised over the targets i: q is transposed to [D, NP] and the scores of one head are
// kept as [j, NP], so the softmax over j is elementwise across rows.
template <typename T>
GST_INLINE void attention(const Params<T>& p, Workspace<T>& ws, int64_t s0, int64_t n,
                          int64_t nAbs, T* out) {
  using V = typename VT<T>::V;
  constexpr int W = VT<T>::W;
  const int64_t D = p.D, H = p.H, hd = D / H, NP = (n + W - 1) / W * W, NV = NP / W;
  const T scale = T(1) / std::sqrt(T(hd));
  const T* qkv = ws.qkv.data() + s0 * 3 * D;
  T* qT = ws.qT.data();  // [D, NP]
  T* st = ws.sc.data();  // [n, NP]
  T* oT = ws.oT.data();  // [D, NP]
  T* den = ws.den.data();  // [NP]
  for (int64_t c = 0; c < D; ++c) {
    for (int64_t i = 0; i < n; ++i) qT[c * NP + i] = qkv[i * 3 * D + c] * scale;
    for (int64_t i = n; i < NP; ++i) qT[c * NP + i] = 0;
  }
  for (int64_t hh = 0; hh < H; ++hh) {
    const int64_t c0 = hh * hd;
    for (int64_t j = 0; j < n; ++j) {  // scores st[j, i] = q_i . k_j (q scaled)
      const T* kj = qkv + j * 3 * D + D + c0;
      for (int64_t v = 0; v < NV; ++v) {
        V acc = vsplat<T>(0);
        for (int64_t d = 0; d < hd; ++d) acc += kj[d] * vload(qT + (c0 + d) * NP + v * W);
        vstore(st + j * NP + v * W, acc);
      }
    }
    for (int64_t v = 0; v < NV; ++v) {  // softmax over all N columns, then the 0/1 mask
      T* sv = st + v * W;
      V mx = nAbs > 0 ? vsplat<T>(0) : vload(sv);
      for (int64_t j = 0; j < n; ++j) {
        V x = vload(sv + j * NP);
        mx = x > mx ? x : mx;
      }
      V z = nAbs > 0 ? T(nAbs) * vexp(-mx) : vsplat<T>(0);
      for (int64_t j = 0; j < n; ++j) {
        V e = vexp(vload(sv + j * NP) - mx);
        vstore(sv + j * NP, e);
        z += e;
      }
      const V invz = 1 / z;
      V dsum = vsplat<T>(0);
      for (int64_t j = 0; j < n; ++j) {
        V w = vload(sv + j * NP) * invz;
        vstore(sv + j * NP, w);
        dsum += w;
      }
      vstore(den + v * W, dsum + T(1e-10));
    }
    for (int64_t v = 0; v < NV; ++v) {  // oT[c, i] = sum_j w[j, i] v_j[c] / den[i]
      const V dv = vload(den + v * W);
      int64_t d = 0;
      for (; d + 8 <= hd; d += 8) {
        V acc[8];
        for (int u = 0; u < 8; ++u) acc[u] = vsplat<T>(0);
        for (int64_t j = 0; j < n; ++j) {
          const V w = vload(st + j * NP + v * W);
          const T* vj = qkv + j * 3 * D + 2 * D + c0 + d;
          for (int u = 0; u < 8; ++u) acc[u] += vj[u] * w;
        }
        for (int u = 0; u < 8; ++u) vstore(oT + (c0 + d + u) * NP + v * W, acc[u] / dv);
      }
      for (; d < hd; ++d) {
        V acc = vsplat<T>(0);
        for (int64_t j = 0; j < n; ++j) {
          acc += qkv[j * 3 * D + 2 * D + c0 + d] * vload(st + j * NP + v * W);
        }
        vstore(oT + (c0 + d) * NP + v * W, acc / dv);
      }
    }
  }
  for (int64_t i = 0; i < n; ++i) {
    T* o = out + (s0 + i) * D;
    for (int64_t c = 0; c < D; ++c) o[c] = oT[c * NP + i];
  }
}

// Spatial block (node embedding + pre-LN layers) on R rows of ws.v [R, 2] grouped in nSlices
// slices ws.start[s]..ws.start[s+1] (each attends among itself; N - size absent) -> returns the
// buffer holding the [R, D] result (ws.x or ws.h).
template <typename T>
GST_INLINE T* spatial(const Params<T>& p, Workspace<T>& ws, int64_t R, int64_t nSlices) {
  const int64_t D = p.D;
  T* x = ws.x.data();
  T* h = ws.h.data();
  T* t = ws.t.data();
  gemm<T>(ws.v.data(), 2, R, p.emb_wt, D, p.emb_b, 2, x, D);
  for (const Layer<T>& ly : p.layers) {
    layerNorm<T>(x, R, D, ly.ln_a_w, ly.ln_a_b, p.ln_eps, h);
    gemm<T>(h, D, R, ly.in_wt, 3 * D, ly.in_b, D, ws.qkv.data(), 3 * D);
    for (int64_t s = 0; s < nSlices; ++s) {
      const int64_t s0 = ws.start[s], n = ws.start[s + 1] - s0;
      if (n > 0) attention<T>(p, ws, s0, n, p.N - n, t);
    }
    gemm<T>(t, D, R, ly.out_wt, D, ly.out_b, D, h, D, /*acc=*/true);  // h += out_proj(a)
    layerNorm<T>(h, R, D, ly.ln_b_w, ly.ln_b_b, p.ln_eps, t);
    gemm<T>(t, D, R, ly.l1_wt, p.F, ly.l1_b, D, ws.ff.data(), p.F, false, /*relu=*/true);
    gemm<T>(ws.ff.data(), p.F, R, ly.l2_wt, D, ly.l2_b, p.F, h, D, /*acc=*/true);  // h += ff
    std::swap(x, h);
  }
  return x;
}

// One LSTM cell update of P rows from ws.gates [P, 4L] (gate order i, f, g, o); first: c = 0.
template <typename T>
GST_INLINE void lstmCell(const Params<T>& p, Workspace<T>& ws, int64_t P, bool first) {
  using V = typename VT<T>::V;
  constexpr int W = VT<T>::W;
  const int64_t L = p.L;
  for (int64_t r = 0; r < P; ++r) {
    const T* g = ws.gates.data() + r * 4 * L;
    T* hr = ws.hs.data() + r * L;
    T* cr = ws.cs.data() + r * L;
    int64_t l = 0;
    for (; l + W <= L; l += W) {
      V ig = vsigmoid(vload(g + l)), fg = vsigmoid(vload(g + L + l));
      V gg = vtanh(vload(g + 2 * L + l)), og = vsigmoid(vload(g + 3 * L + l));
      V c = first ? ig * gg : fg * vload(cr + l) + ig * gg;
      vstore(cr + l, c);
      vstore(hr + l, og * vtanh(c));
    }
    for (; l < L; ++l) {
      auto sig = [](T v) { return T(1) / (T(1) + std::exp(-v)); };
      const T ig = sig(g[l]), fg = sig(g[L + l]), gg = std::tanh(g[2 * L + l]), og = sig(g[3 * L + l]);
      const T c = first ? ig * gg : fg * cr[l] + ig * gg;
      cr[l] = c;
      hr[l] = og * std::tanh(c);
    }
  }
}

// raw[r, k, :] = hidden2pos(h[r]) for P rows (head weight [5, L], dot products over L).
template <typename T>
GST_INLINE void head(const Params<T>& p, Workspace<T>& ws, int64_t P, int64_t k) {
  using V = typename VT<T>::V;
  constexpr int W = VT<T>::W;
  const int64_t L = p.L, LV = L / W * W;
  for (int64_t r = 0; r < P; ++r) {
    const T* hr = ws.hs.data() + r * L;
    T* o = ws.raw.data() + (r * p.K + k) * 5;
    for (int j = 0; j < 5; ++j) {
      const T* wj = p.head_w + j * L;
      V acc = vsplat<T>(0);
      for (int64_t l = 0; l < LV; l += W) acc += vload(hr + l) * vload(wj + l);
      T s = hsum<T>(acc) + p.head_b[j];
      for (int64_t l = LV; l < L; ++l) s += hr[l] * wj[l];
      o[j] = s;
    }
  }
}

template <typename T>
GST_INLINE void toParams(const T* raw, T* out) {
  out[0] = raw[0];
  out[1] = raw[1];
  out[2] = std::exp(raw[2]);
  out[3] = std::exp(raw[3]);
  out[4] = std::tanh(raw[4]);
}

template <typename T>
GST_INLINE void sceneForward(const Params<T>& p, int64_t b, Workspace<T>& ws) {
  const int64_t M = p.M, N = p.N, K = p.K, D = p.D, L = p.L, G = 4 * L;
  const bool* rel = p.rel + b * M * N;
  const bool* pm = p.pm + b * N;
  T* out = p.out + b * N * K * 5;
  // defaults: the head of a zero LSTM state
  T zeroHead[5];
  toParams<T>(p.head_b, zeroHead);
  for (int64_t i = 0; i < N * K; ++i) std::memcpy(out + i * 5, zeroHead, sizeof(zeroHead));
  int64_t P = 0;
  for (int64_t i = 0; i < N; ++i) {
    if (pm[i]) ws.pedOf[P++] = i;
  }
  if (P == 0) return;

  // observed steps: present rows of every step in one spatial call (one slice per step)
  const T* disp = p.disp + b * M * N * 2;
  int64_t R = 0;
  for (int64_t t = 0; t < M; ++t) {
    ws.start[t] = R;
    for (int64_t i = 0; i < N; ++i) {
      if (rel[t * N + i]) {
        ws.v[2 * R] = disp[(t * N + i) * 2];
        ws.v[2 * R + 1] = disp[(t * N + i) * 2 + 1];
        ws.rowOf[t * N + i] = R++;
      } else {
        ws.rowOf[t * N + i] = -1;
      }
    }
  }
  ws.start[M] = R;
  T* xs = spatial<T>(p, ws, R, M);
  gemm<T>(xs, D, R, p.wih_t, G, p.lstm_b, D, ws.pre.data(), G);  // input part of the gates

  // LSTM over the observed steps for the predicted pedestrians (zero input where rel = 0)
  for (int64_t t = 0; t < M; ++t) {
    for (int64_t r = 0; r < P; ++r) {
      const int64_t row = ws.rowOf[t * N + ws.pedOf[r]];
      const T* src = row >= 0 ? ws.pre.data() + row * G : p.lstm_b;
      std::memcpy(ws.gates.data() + r * G, src, G * sizeof(T));
    }
    if (t > 0) gemm<T>(ws.hs.data(), L, P, p.whh_t, G, nullptr, L, ws.gates.data(), G, true);
    lstmCell<T>(p, ws, P, t == 0);
  }
  head<T>(p, ws, P, 0);

  // recursive decoding: mu fed back, attention among the predicted pedestrians
  ws.start[0] = 0;
  ws.start[1] = P;
  for (int64_t k = 1; k < K; ++k) {
    for (int64_t r = 0; r < P; ++r) {
      ws.v[2 * r] = ws.raw[(r * K + k - 1) * 5];
      ws.v[2 * r + 1] = ws.raw[(r * K + k - 1) * 5 + 1];
    }
    T* e = spatial<T>(p, ws, P, 1);
    gemm<T>(e, D, P, p.wih_t, G, p.lstm_b, D, ws.gates.data(), G);
    gemm<T>(ws.hs.data(), L, P, p.whh_t, G, nullptr, L, ws.gates.data(), G, true);
    lstmCell<T>(p, ws, P, false);
    head<T>(p, ws, P, k);
  }
  for (int64_t r = 0; r < P; ++r) {
    const int64_t i = ws.pedOf[r];
    for (int64_t k = 0; k < K; ++k) toParams<T>(ws.raw.data() + (r * K + k) * 5, out + (i * K + k) * 5);
  }
}

GST_CLONES void sceneForwardF(const Params<float>& p, int64_t b, Workspace<float>& ws) {
  sceneForward<float>(p, b, ws);
}
GST_CLONES void sceneForwardD(const Params<double>& p, int64_t b, Workspace<double>& ws) {
  sceneForward<double>(p, b, ws);
}
void sceneForwardAny(const Params<float>& p, int64_t b, Workspace<float>& ws) {
  sceneForwardF(p, b, ws);
}
void sceneForwardAny(const Params<double>& p, int64_t b, Workspace<double>& ws) {
  sceneForwardD(p, b, ws);
}

// ---- torch binding -------------------------------------------------------------------------

template <typename T>
void runForward(const at::Tensor& disp, const at::Tensor& rel, const at::Tensor& pm,
                const std::vector<at::Tensor>& w, int64_t nHeads, int64_t nLayers, int64_t K,
                double lnEps, at::Tensor& out) {
  Params<T> p;
  p.B = disp.size(0);
  p.M = disp.size(1);
  p.N = disp.size(2);
  p.K = K;
  p.D = w[1].numel();
  p.H = nHeads;
  p.NL = nLayers;
  p.F = w[2 + 9].numel();  // linear1 bias of layer 0
  p.L = w[2 + 12 * nLayers + 1].size(0);
  p.ln_eps = T(lnEps);
  p.disp = disp.const_data_ptr<T>();
  p.rel = rel.const_data_ptr<bool>();
  p.pm = pm.const_data_ptr<bool>();
  p.emb_wt = w[0].const_data_ptr<T>();
  p.emb_b = w[1].const_data_ptr<T>();
  for (int64_t l = 0; l < nLayers; ++l) {
    const at::Tensor* q = w.data() + 2 + 12 * l;
    p.layers.push_back({q[0].const_data_ptr<T>(), q[1].const_data_ptr<T>(),
                        q[2].const_data_ptr<T>(), q[3].const_data_ptr<T>(),
                        q[4].const_data_ptr<T>(), q[5].const_data_ptr<T>(),
                        q[6].const_data_ptr<T>(), q[7].const_data_ptr<T>(),
                        q[8].const_data_ptr<T>(), q[9].const_data_ptr<T>(),
                        q[10].const_data_ptr<T>(), q[11].const_data_ptr<T>()});
  }
  const int64_t o = 2 + 12 * nLayers;
  p.wih_t = w[o].const_data_ptr<T>();
  p.whh_t = w[o + 1].const_data_ptr<T>();
  p.lstm_b = w[o + 2].const_data_ptr<T>();
  p.head_w = w[o + 3].const_data_ptr<T>();
  p.head_b = w[o + 4].const_data_ptr<T>();
  p.out = out.mutable_data_ptr<T>();
  // Scenes are handed out one at a time from a shared counter (load balance on shared cores);
  // fewer than kParallel scenes run on the calling thread.
  constexpr int64_t kParallel = 2;
  std::atomic<int64_t> next{0};
  const int64_t B = p.B;
  at::parallel_for(0, B, kParallel, [&](int64_t, int64_t) {
    Workspace<T> ws(p);  // once per thread
    for (int64_t b = next++; b < B; b = next++) sceneForwardAny(p, b, ws);
  });
}

at::Tensor gstForward(const at::Tensor& disp, const at::Tensor& rel, const at::Tensor& pm,
                      at::TensorList weights, int64_t nHeads, int64_t nLayers, int64_t predLen,
                      double lnEps) {
  TORCH_CHECK(disp.dim() == 4 && disp.size(3) == 2, "disp must be [B, M, N, 2]");
  const int64_t B = disp.size(0), M = disp.size(1), N = disp.size(2);
  const auto dtype = disp.scalar_type();
  TORCH_CHECK(dtype == at::kFloat || dtype == at::kDouble, "float32 or float64 required");
  TORCH_CHECK(nHeads >= 1 && nLayers >= 1 && predLen >= 1, "bad GST configuration");
  TORCH_CHECK(static_cast<int64_t>(weights.size()) == 2 + 12 * nLayers + 5,
              "expected ", 2 + 12 * nLayers + 5, " weight tensors, got ", weights.size());
  const auto check = &crowdrl::checkTensor;
  check(disp, "disp", {B, M, N, 2}, dtype);
  check(rel, "rel", {B, M, N}, at::kBool);
  check(pm, "pred_mask", {B, N}, at::kBool);
  const int64_t D = weights[1].numel();
  TORCH_CHECK(D % nHeads == 0, "d_model ", D, " not divisible by n_heads ", nHeads);
  const int64_t F = weights[2 + 9].numel();
  const int64_t o = 2 + 12 * nLayers;
  const int64_t G = weights[o + 2].numel(), L = G / 4;
  std::vector<at::Tensor> w(weights.begin(), weights.end());
  check(w[0], "node_embedding.weight^T", {2, D}, dtype);
  check(w[1], "node_embedding.bias", {D}, dtype);
  for (int64_t l = 0; l < nLayers; ++l) {
    const int64_t q = 2 + 12 * l;
    check(w[q], "norm_node.weight", {D}, dtype);
    check(w[q + 1], "norm_node.bias", {D}, dtype);
    check(w[q + 2], "in_proj_weight^T", {D, 3 * D}, dtype);
    check(w[q + 3], "in_proj_bias", {3 * D}, dtype);
    check(w[q + 4], "out_proj.weight^T", {D, D}, dtype);
    check(w[q + 5], "out_proj.bias", {D}, dtype);
    check(w[q + 6], "norm1_node.weight", {D}, dtype);
    check(w[q + 7], "norm1_node.bias", {D}, dtype);
    check(w[q + 8], "linear1.weight^T", {D, F}, dtype);
    check(w[q + 9], "linear1.bias", {F}, dtype);
    check(w[q + 10], "linear2.weight^T", {F, D}, dtype);
    check(w[q + 11], "linear2.bias", {D}, dtype);
  }
  check(w[o], "lstm.weight_ih^T", {D, G}, dtype);
  check(w[o + 1], "lstm.weight_hh^T", {L, G}, dtype);
  check(w[o + 2], "lstm.bias", {G}, dtype);
  check(w[o + 3], "hidden2pos.weight", {5, L}, dtype);
  check(w[o + 4], "hidden2pos.bias", {5}, dtype);
  at::Tensor out = at::empty({B, N, predLen, 5}, disp.options());
  if (B * N == 0) return out;
  if (dtype == at::kFloat) {
    runForward<float>(disp, rel, pm, w, nHeads, nLayers, predLen, lnEps, out);
  } else {
    runForward<double>(disp, rel, pm, w, nHeads, nLayers, predLen, lnEps, out);
  }
  return out;
}

}  // namespace

TORCH_LIBRARY(crowdrl_gst, m) {
  m.def(
      "forward(Tensor disp, Tensor rel, Tensor pred_mask, Tensor[] weights, int n_heads, "
      "int n_layers, int pred_len, float ln_eps) -> Tensor");
}

TORCH_LIBRARY_IMPL(crowdrl_gst, CPU, m) { m.impl("forward", &gstForward); }
