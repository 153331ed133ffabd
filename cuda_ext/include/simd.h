// A minimal SIMD layer for the CPU kernels: one register type per scalar type.
//
// With AVX2 + FMA (the build passes -march=native) float uses __m256 (8 lanes) and double
// __m256d (4 lanes); anywhere else both fall back to one scalar lane, which keeps the kernels
// correct (and lets the compiler vectorise what it can). Only the few operations the kernels
// need are here: load/store (unaligned), broadcast, fused multiply-add, max, exp, horizontal
// sums.
#pragma once

#include <cmath>
#include <cstdint>

#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#define AUTOLOOP_SIMD_AVX2 1
#endif

// Keeps a register-blocked kernel out of line: inlined into a large caller, GCC tends to keep
// its accumulator arrays on the stack instead of in registers.
#if defined(__GNUC__)
#define AUTOLOOP_NOINLINE __attribute__((noinline))
#else
#define AUTOLOOP_NOINLINE
#endif

namespace autoloop {
namespace simd {

// Generic single-lane fallback.
template <typename T>
struct Vec {
  using reg = T;
  static constexpr int width = 1;
  static inline reg zero() { return T(0); }
  static inline reg set1(T v) { return v; }
  static inline reg load(const T* p) { return *p; }
  static inline void store(T* p, reg v) { *p = v; }
  static inline reg fma(reg a, reg b, reg c) { return a * b + c; }
  static inline reg max(reg a, reg b) { return a < b ? b : a; }
  static inline reg exp(reg v) { return std::exp(v); }
  static inline T sum(reg v) { return v; }
  // out[i] = sum of the lanes of acc[i], i < 8
  static inline void sum8(const reg* acc, T* out) {
    for (int i = 0; i < 8; ++i) out[i] = acc[i];
  }
  // out[i] = sum of the lanes of a_i, i < 4
  static inline void sum4(reg a0, reg a1, reg a2, reg a3, T* out) {
    out[0] = a0, out[1] = a1, out[2] = a2, out[3] = a3;
  }
};

#ifdef AUTOLOOP_SIMD_AVX2
template <>
struct Vec<float> {
  using reg = __m256;
  static constexpr int width = 8;
  static inline reg zero() { return _mm256_setzero_ps(); }
  static inline reg set1(float v) { return _mm256_set1_ps(v); }
  static inline reg load(const float* p) { return _mm256_loadu_ps(p); }
  static inline void store(float* p, reg v) { _mm256_storeu_ps(p, v); }
  static inline reg fma(reg a, reg b, reg c) { return _mm256_fmadd_ps(a, b, c); }
  static inline reg max(reg a, reg b) { return _mm256_max_ps(a, b); }
  // e^v to about 2 ulp on [-87, 88] (inputs are clamped there; e^-87 is ~1e-38): v = n ln2 + r
  // with |r| <= ln2 / 2, e^r by its degree-6 Taylor-like minimax polynomial, 2^n built in the
  // exponent bits. The coefficients are the classic single-precision ones for this range.
  static inline reg exp(reg v) {
    v = _mm256_min_ps(_mm256_max_ps(v, _mm256_set1_ps(-87.0f)), _mm256_set1_ps(88.0f));
    const reg n = _mm256_round_ps(_mm256_mul_ps(v, _mm256_set1_ps(1.44269504088896341f)),
                                  _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    reg r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693359375f), v);  // ln2 in two parts: exact n*hi
    r = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.12194440e-4f), r);
    reg p = _mm256_set1_ps(1.9875691500e-4f);
    p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.3981999507e-3f));
    p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(8.3334519073e-3f));
    p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(4.1665795894e-2f));
    p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.6666665459e-1f));
    p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(5.0000001201e-1f));
    p = _mm256_fmadd_ps(p, _mm256_mul_ps(r, r), _mm256_add_ps(r, _mm256_set1_ps(1.0f)));
    const __m256i e = _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
    return _mm256_mul_ps(p, _mm256_castsi256_ps(e));
  }
  static inline float sum(reg v) {
    __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
    s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    s = _mm_add_ss(s, _mm_movehdup_ps(s));
    return _mm_cvtss_f32(s);
  }
  // eight horizontal sums at once (a transpose-and-add tree instead of eight separate sums)
  static inline void sum8(const reg* a, float* out) {
    const __m256 s01 = _mm256_hadd_ps(a[0], a[1]), s23 = _mm256_hadd_ps(a[2], a[3]);
    const __m256 s45 = _mm256_hadd_ps(a[4], a[5]), s67 = _mm256_hadd_ps(a[6], a[7]);
    const __m256 s0123 = _mm256_hadd_ps(s01, s23), s4567 = _mm256_hadd_ps(s45, s67);
    const __m256 lo = _mm256_permute2f128_ps(s0123, s4567, 0x20);
    const __m256 hi = _mm256_permute2f128_ps(s0123, s4567, 0x31);
    _mm256_storeu_ps(out, _mm256_add_ps(lo, hi));
  }
  static inline void sum4(reg a0, reg a1, reg a2, reg a3, float* out) {
    const __m256 s = _mm256_hadd_ps(_mm256_hadd_ps(a0, a1), _mm256_hadd_ps(a2, a3));
    _mm_storeu_ps(out, _mm_add_ps(_mm256_castps256_ps128(s), _mm256_extractf128_ps(s, 1)));
  }
};

template <>
struct Vec<double> {
  using reg = __m256d;
  static constexpr int width = 4;
  static inline reg zero() { return _mm256_setzero_pd(); }
  static inline reg set1(double v) { return _mm256_set1_pd(v); }
  static inline reg load(const double* p) { return _mm256_loadu_pd(p); }
  static inline void store(double* p, reg v) { _mm256_storeu_pd(p, v); }
  static inline reg fma(reg a, reg b, reg c) { return _mm256_fmadd_pd(a, b, c); }
  static inline reg max(reg a, reg b) { return _mm256_max_pd(a, b); }
  static inline reg exp(reg v) {  // float64 is for tests: exact std::exp lane by lane
    alignas(32) double lanes[4];
    _mm256_store_pd(lanes, v);
    for (double& x : lanes) x = std::exp(x);
    return _mm256_load_pd(lanes);
  }
  static inline double sum(reg v) {
    __m128d s = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd(v, 1));
    return _mm_cvtsd_f64(_mm_add_sd(s, _mm_unpackhi_pd(s, s)));
  }
  static inline void sum8(const reg* a, double* out) {
    for (int i = 0; i < 8; ++i) out[i] = sum(a[i]);
  }
  static inline void sum4(reg a0, reg a1, reg a2, reg a3, double* out) {
    const __m256d s01 = _mm256_hadd_pd(a0, a1), s23 = _mm256_hadd_pd(a2, a3);
    _mm256_storeu_pd(out, _mm256_add_pd(_mm256_permute2f128_pd(s01, s23, 0x20),
                                        _mm256_permute2f128_pd(s01, s23, 0x31)));
  }
};
#endif

}  // namespace simd
}  // namespace autoloop
