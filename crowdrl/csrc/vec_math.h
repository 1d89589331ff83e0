// Shared by crowdrl's native CPU extensions: fixed-width SIMD vectors (GCC vector extensions,
// 64 bytes: one AVX-512 register, two AVX2 ones, four SSE ones, whatever the target_clones
// variant compiles to) and a branch-free exp on them.
#pragma once

#include <cstdint>
#include <cstring>

#define CROWDRL_VEC_INLINE inline __attribute__((always_inline))

// CROWDRL_VEC_BYTES: the vector width (64 = one AVX-512 register; 32 = one AVX2 register, set
// by the Python loaders on CPUs without AVX-512, where GCC lowers 64-byte vectors badly).
#ifndef CROWDRL_VEC_BYTES
#define CROWDRL_VEC_BYTES 64
#endif

namespace crowdrl::vec {

template <typename T>
struct VT;
template <>
struct VT<float> {
  typedef float V __attribute__((vector_size(CROWDRL_VEC_BYTES)));
  typedef int32_t I __attribute__((vector_size(CROWDRL_VEC_BYTES)));
  static constexpr int W = CROWDRL_VEC_BYTES / 4;
};
template <>
struct VT<double> {
  typedef double V __attribute__((vector_size(CROWDRL_VEC_BYTES)));
  typedef int64_t I __attribute__((vector_size(CROWDRL_VEC_BYTES)));
  static constexpr int W = CROWDRL_VEC_BYTES / 8;
};

template <typename T>
CROWDRL_VEC_INLINE typename VT<T>::V vload(const T* p) {
  typename VT<T>::V v;
  std::memcpy(&v, p, sizeof(v));
  return v;
}
template <typename T>
CROWDRL_VEC_INLINE void vstore(T* p, typename VT<T>::V v) {
  std::memcpy(p, &v, sizeof(v));
}
template <typename T>
CROWDRL_VEC_INLINE typename VT<T>::V vsplat(T x) {
  typename VT<T>::V v = {};
  return v + x;
}

// exp(x): x = n ln2 + r, |r| <= ln2 / 2, exp(r) by a polynomial, 2^n from the exponent bits.
CROWDRL_VEC_INLINE VT<float>::V vexp(VT<float>::V x) {
  using V = VT<float>::V;
  using I = VT<float>::I;
  x = x < -87.3f ? vsplat(-87.3f) : x;
  x = x > 88.3f ? vsplat(88.3f) : x;
  const float magic = 12582912.0f;  // 1.5 * 2^23: adding it rounds to an integer
  V t = x * 1.44269504088896341f + magic;
  V n = t - magic;
  V r = x - n * 0.693359375f;
  r = r - n * -2.12194440e-4f;
  V p = vsplat(1.9875691500e-4f);
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * (r * r) + r + 1.0f;
  I e = (__builtin_convertvector(n, I) + 127) << 23;
  V s;
  std::memcpy(&s, &e, sizeof(s));
  return p * s;
}

CROWDRL_VEC_INLINE VT<double>::V vexp(VT<double>::V x) {
  using V = VT<double>::V;
  using I = VT<double>::I;
  x = x < -708.0 ? vsplat(-708.0) : x;
  x = x > 709.0 ? vsplat(709.0) : x;
  const double magic = 6755399441055744.0;  // 1.5 * 2^52
  V t = x * 1.4426950408889634074 + magic;
  V n = t - magic;
  V r = x - n * 6.93145751953125e-1;
  r = r - n * 1.42860682030941723212e-6;
  // Taylor series to degree 13: truncation < 1e-17 relative on |r| <= 0.347
  V p = vsplat(1.0 / 6227020800.0);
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
  p = p * (r * r) + r + 1.0;
  I e = (__builtin_convertvector(n, I) + 1023) << 52;
  V s;
  std::memcpy(&s, &e, sizeof(s));
  return p * s;
}

// sigmoid and tanh from vexp (the GRU / LSTM gates)
template <typename V>
CROWDRL_VEC_INLINE V vsigmoid(V x) {
  return 1 / (1 + vexp(-x));
}
template <typename V>
CROWDRL_VEC_INLINE V vtanh(V x) {
  return 2 / (1 + vexp(-2 * x)) - 1;
}

}  // namespace crowdrl::vec
