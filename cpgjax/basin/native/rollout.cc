// The fused basin rollout on the CPU: a block of starts stays in registers and L1
// for every step and checkpoint of the sweep; each hidden layer is a register-
// blocked GEMM with its bias and tanh applied before anything is stored.
//
// Layout: starts run along vector lanes (VL floats per vector, G vectors per
// block), so every operation of the step is a full-width vector operation and
// the D-wide layers are broadcast multiply-adds. Float32 throughout, FMAs
// contracted (results differ from the XLA rollout at float32 rounding).
//
// The packed parameters (native.pack in __init__.py builds them, float32):
//   for f1 then f2: w0 [D][W], b0 [W], L times (wh [W(k)][W(j)], bh [W]),
//                   wl [W(k)][D], bl [D]
//   dt_base, contraction, base scalars [n_base], tol^2,
//   polyline a [M][D], ab [M][D], inv_len2 [M].
// f1 has centre/scale folded into its first layer, f2 omega*dt*scale into its last.

#include <cstdint>
#include <cstring>
#include <thread>
#include <vector>

#if defined(__AVX__)
#include <immintrin.h>
#endif

#include "xla/ffi/api/ffi.h"

namespace {

// One vector is one hardware register: a vector wider than the registers splits into several and the
// G x JB accumulators below no longer fit (on a 2-core AVX2 VM, 16-float vectors in 16 ymm registers
// spilled and ran 3.9 x slower than XLA's own rollout). CPGJAX_VL / CPGJAX_G override (tuning only).
#if defined(CPGJAX_VL)
constexpr int VL = CPGJAX_VL;
#elif defined(__AVX512F__)
#define CPGJAX_ZMM 1     // the AVX-512 intrinsics below take one vf as one __m512
constexpr int VL = 16;  // one zmm register (32 of them)
#elif defined(__AVX__)
#define CPGJAX_YMM 1     // ... and the AVX ones one vf as one __m256
constexpr int VL = 8;   // one ymm register (16 of them)
#else
constexpr int VL = 4;   // one xmm / NEON register
#endif
// G x JB accumulators, plus G inputs and a broadcast, must fit the register file. On the 2-core AVX-512
// VM of issue 3 (width 64) 3 x 8 ran 11-13 M steps/s; 2 x 8 10.6, 4 x 4 9.3, 4 x 8 (spills) 8.9, 1 x 16 7.0.
#if defined(CPGJAX_G)
constexpr int G = CPGJAX_G;
#elif defined(__AVX512F__) || defined(__aarch64__)
constexpr int G = 3;    // 24 accumulators of 32 registers
#else
constexpr int G = 3;    // x JB = 4 below: 12 accumulators + 3 inputs + 1 broadcast = 16 registers
#endif
// Outputs per register block of a hidden layer (widths must be a multiple of 8, so of JB). On the 2-core
// AVX2 VM (heart at width 64, 9216 starts x 1000 Euler steps, 2 threads): G x JB = 3 x 4: 2.8 s; 2 x 8
// (some spill): 3.3-3.6 s; 1 x 8: 3.8 s; 16-float vectors, 3 x 8 (as AVX-512): 14-31 s; XLA's rollout 4.5 s.
#if defined(CPGJAX_JB)
constexpr int JB = CPGJAX_JB;
#elif defined(CPGJAX_ZMM) || defined(__aarch64__)
constexpr int JB = 8;
#else
constexpr int JB = 4;
#endif
constexpr int BLOCK = VL * G;
constexpr int MAX_D = 8;
constexpr int MAX_W = 256;
constexpr int MAX_L = 8;

typedef float vf __attribute__((vector_size(VL * 4)));
typedef int32_t vi __attribute__((vector_size(VL * 4)));

static inline vf splat(float x) { return vf{} + x; }  // a broadcast at any VL

static inline vf vmin(vf a, vf b) {
#if defined(CPGJAX_ZMM)
  return (vf)_mm512_min_ps((__m512)a, (__m512)b);
#elif defined(CPGJAX_YMM)
  return (vf)_mm256_min_ps((__m256)a, (__m256)b);
#else
  return a < b ? a : b;
#endif
}

static inline vf vmax(vf a, vf b) {
#if defined(CPGJAX_ZMM)
  return (vf)_mm512_max_ps((__m512)a, (__m512)b);
#elif defined(CPGJAX_YMM)
  return (vf)_mm256_max_ps((__m256)a, (__m256)b);
#else
  return a > b ? a : b;
#endif
}

// 1/q to ~1 ulp: the 14-bit hardware estimate and one Newton step (here q >= 1).
static inline vf vrecip(vf q) {
#if defined(CPGJAX_ZMM)
  vf r = (vf)_mm512_rcp14_ps((__m512)q);
  return r * (splat(2.0f) - q * r);
#elif defined(CPGJAX_YMM)  // the 12-bit estimate, two Newton steps (a division takes ~5 x as long on AVX2)
  vf r = (vf)_mm256_rcp_ps((__m256)q);
  r = r * (splat(2.0f) - q * r);
  return r * (splat(2.0f) - q * r);
#else
  return splat(1.0f) / q;
#endif
}

// x with its magnitude clamped to at most c (c > 0): one vrangeps where AVX512DQ has it.
static inline vf vclamp_abs(vf x, float c) {
#if defined(CPGJAX_ZMM) && defined(__AVX512DQ__)
  return (vf)_mm512_range_ps((__m512)x, _mm512_set1_ps(c), 0x2);  // min |.|, sign of x
#else
  return vmax(vmin(x, splat(c)), splat(-c));
#endif
}

// tanh(x) ~ x P(x^2) / Q(x^2) on |x| <= 9, +-1 beyond: the coefficients of
// fused.TANH_P / TANH_Q (minimax relative error 2.1e-8 before float32 rounding).
static inline vf vtanh(vf x) {
  x = vclamp_abs(x, 9.0f);
  vf t = x * x;
  vf p = splat(1.3354904500028376e-08f);
  p = p * t + 2.0609266805529996e-05f;
  p = p * t + 0.003495599762806732f;
  p = p * t + 0.13381035585396106f;
  p = p * t + 0.9999999794932766f;
  vf q = splat(7.776660396889955e-07f);
  q = q * t + 0.00032856535435930173f;
  q = q * t + 0.02587702692129858f;
  q = q * t + 0.46714351189455294f;
  q = q * t + 1.0f;
  vf y = x * p * vrecip(q);
  return vclamp_abs(y, 1.0f);  // float32 rounding in P/Q can overshoot 1 by ~2 ulp near the clamp
}

struct Net {
  const float *w0, *b0;          // [D][W], [W]
  const float *wh[MAX_L], *bh[MAX_L];  // [W][W] (k-major), [W]
  const float *wl, *bl;          // [W][D], [D]
  int L;
};

struct Config {
  int D, W, L1, L2, base, n_base, M, method, n_ckpt, every;
};

struct Params {
  Net f1, f2;
  float dt_base, contraction, tol2;
  float base[4];
  const float *pa, *pab, *pinv;
};

static const float *take_net(Net *n, const float *p, int D, int W, int L) {
  n->L = L;
  n->w0 = p; p += D * W;
  n->b0 = p; p += W;
  for (int l = 0; l < L; ++l) {
    n->wh[l] = p; p += W * W;
    n->bh[l] = p; p += W;
  }
  n->wl = p; p += W * D;
  n->bl = p; p += D;
  return p;
}

int64_t pack_size(const Config &c) {
  auto net = [&](int L) { return (int64_t)c.D * c.W + c.W + (int64_t)L * (c.W * c.W + c.W) + c.W * c.D + c.D; };
  return net(c.L1) + net(c.L2) + 3 + c.n_base + (int64_t)c.M * (2 * c.D + 1);
}

// Scratch of one block: two hidden activations [W][G] vectors.
struct Scratch {
  vf h[2][MAX_W][G];
};

// out[j] = tanh(b[j] + sum_k w[k][j] in[k]) for j < W: JB outputs at a time, in registers.
static inline void hidden(const float *w, const float *b, int W, const vf (*in)[G], vf (*out)[G]) {
  for (int j0 = 0; j0 < W; j0 += JB) {
    vf acc[JB][G];
#pragma GCC unroll 16
    for (int jj = 0; jj < JB; ++jj)
#pragma GCC unroll 4
      for (int g = 0; g < G; ++g) acc[jj][g] = splat(b[j0 + jj]);
    const float *wk = w + j0;
#pragma GCC unroll 2
    for (int k = 0; k < W; ++k, wk += W) {
      vf x[G];
#pragma GCC unroll 4
      for (int g = 0; g < G; ++g) x[g] = in[k][g];
#pragma GCC unroll 16
      for (int jj = 0; jj < JB; ++jj) {
        vf s = splat(wk[jj]);
#pragma GCC unroll 4
        for (int g = 0; g < G; ++g) acc[jj][g] += s * x[g];
      }
    }
#pragma GCC unroll 16
    for (int jj = 0; jj < JB; ++jj)
#pragma GCC unroll 4
      for (int g = 0; g < G; ++g) out[j0 + jj][g] = vtanh(acc[jj][g]);
  }
}

// The MLP on a block: x [D][G] -> y [D][G].
template <int D>
static inline void mlp(const Net &n, int W, const vf (*x)[G], vf (*y)[G], Scratch &s) {
  vf(*h)[G] = s.h[0];
  for (int j = 0; j < W; ++j) {
    vf acc[G];
    for (int g = 0; g < G; ++g) acc[g] = splat(n.b0[j]);
#pragma GCC unroll 16
    for (int i = 0; i < D; ++i) {
      vf w = splat(n.w0[i * W + j]);
      for (int g = 0; g < G; ++g) acc[g] += w * x[i][g];
    }
    for (int g = 0; g < G; ++g) h[j][g] = vtanh(acc[g]);
  }
  int cur = 0;
  for (int l = 0; l < n.L; ++l) {
    hidden(n.wh[l], n.bh[l], W, s.h[cur], s.h[1 - cur]);
    cur = 1 - cur;
  }
  h = s.h[cur];
  vf a[D][G];  // every output in one pass over h
#pragma GCC unroll 16
  for (int i = 0; i < D; ++i)
    for (int g = 0; g < G; ++g) a[i][g] = splat(n.bl[i]);
  for (int k = 0; k < W; ++k) {
#pragma GCC unroll 16
    for (int i = 0; i < D; ++i) {
      vf w = splat(n.wl[k * D + i]);
#pragma GCC unroll 4
      for (int g = 0; g < G; ++g) a[i][g] += w * h[k][g];
    }
  }
#pragma GCC unroll 16
  for (int i = 0; i < D; ++i)
    for (int g = 0; g < G; ++g) y[i][g] = a[i][g];
}

// dq for one Euler step (dt folded into f2): f2(base step of f1(q)).
template <int D>
static inline void increment(const Params &P, const Config &c, const vf (*q)[G], vf (*dq)[G], Scratch &s) {
  vf p[D][G];
  mlp<D>(P.f1, c.W, q, p, s);
  for (int g = 0; g < G; ++g) {
    vf x = p[0][g], y = p[1][g], dx, dy;
    if (c.base == 0) {  // Hopf (seed eq. 9)
      vf r = splat(P.base[0]) - (x * x + y * y);
      dx = x * r - P.base[1] * y;
      dy = y * r + P.base[1] * x;
    } else {  // Van der Pol
      dx = y;
      dy = P.base[0] * (1.0f - x * x) * y - x;
    }
    p[0][g] = x + dx * P.dt_base;
    p[1][g] = y + dy * P.dt_base;
    for (int j = 2; j < D; ++j) p[j][g] = p[j][g] - P.contraction * p[j][g] * P.dt_base;
  }
  mlp<D>(P.f2, c.W, p, dq, s);
}

template <int D>
static inline void step(const Params &P, const Config &c, vf (*q)[G], Scratch &s) {
  vf k1[D][G];
  increment<D>(P, c, q, k1, s);
  if (c.method == 0) {
    for (int j = 0; j < D; ++j)
      for (int g = 0; g < G; ++g) q[j][g] += k1[j][g];
    return;
  }
  vf t[D][G], k2[D][G], k3[D][G], k4[D][G];
  for (int j = 0; j < D; ++j)
    for (int g = 0; g < G; ++g) t[j][g] = q[j][g] + 0.5f * k1[j][g];
  increment<D>(P, c, t, k2, s);
  for (int j = 0; j < D; ++j)
    for (int g = 0; g < G; ++g) t[j][g] = q[j][g] + 0.5f * k2[j][g];
  increment<D>(P, c, t, k3, s);
  for (int j = 0; j < D; ++j)
    for (int g = 0; g < G; ++g) t[j][g] = q[j][g] + k3[j][g];
  increment<D>(P, c, t, k4, s);
  for (int j = 0; j < D; ++j)
    for (int g = 0; g < G; ++g)
      q[j][g] += (k1[j][g] + 2.0f * k2[j][g] + 2.0f * k3[j][g] + k4[j][g]) * (1.0f / 6.0f);
}

// Squared distance of each start to the polyline (the checkpoint test).
template <int D>
static inline void dist2(const Params &P, const Config &c, const vf (*q)[G], vf *d2) {
  for (int g = 0; g < G; ++g) d2[g] = splat(__builtin_inff());
  for (int m = 0; m < c.M; ++m) {
    const float *a = P.pa + m * D, *ab = P.pab + m * D;
    for (int g = 0; g < G; ++g) {
      vf s = splat(0.0f);
      for (int j = 0; j < D; ++j) s += (q[j][g] - a[j]) * ab[j];
      vf t = vmax(vmin(s * P.pinv[m], splat(1.0f)), splat(0.0f));
      vf r2 = splat(0.0f);
      for (int j = 0; j < D; ++j) {
        vf r = (q[j][g] - a[j]) - t * ab[j];
        r2 += r * r;
      }
      d2[g] = vmin(d2[g], r2);
    }
  }
}

static bool unpack(const float *pack, const Config &c, Params *P) {
  if (c.D < 2 || c.D > MAX_D || c.W < JB || c.W > MAX_W || c.W % JB || c.L1 > MAX_L || c.L2 > MAX_L ||
      c.n_base > 4 || c.M < 1)
    return false;
  const float *p = take_net(&P->f1, pack, c.D, c.W, c.L1);
  p = take_net(&P->f2, p, c.D, c.W, c.L2);
  P->dt_base = p[0];
  P->contraction = p[1];
  for (int i = 0; i < c.n_base; ++i) P->base[i] = p[2 + i];
  P->tol2 = p[2 + c.n_base];
  p += 3 + c.n_base;
  P->pa = p; p += c.M * c.D;
  P->pab = p; p += c.M * c.D;
  P->pinv = p;
  return true;
}

// One block of BLOCK starts, q0/q [BLOCK][D] row-major, far [BLOCK]: the whole sweep.
template <int D>
static void run_block(const Params &P, const Config &c, const float *q0, float *qo, int32_t *far, int n) {
  alignas(64) vf q[D][G];
  alignas(64) Scratch s;
  alignas(64) float buf[D][BLOCK];
  for (int i = 0; i < BLOCK; ++i)
    for (int j = 0; j < D; ++j) buf[j][i] = q0[(i < n ? i : n - 1) * D + j];
  for (int j = 0; j < D; ++j) std::memcpy(&q[j][0], buf[j], sizeof(float) * BLOCK);
  vf d2[G];
  vi fr[G];
  dist2<D>(P, c, q, d2);
  for (int g = 0; g < G; ++g) fr[g] = d2[g] <= P.tol2 ? vi{} - 1 : vi{};
  for (int k = 1; k <= c.n_ckpt; ++k) {
    for (int e = 0; e < c.every; ++e) step<D>(P, c, q, s);
    dist2<D>(P, c, q, d2);
    // `<=` is false for NaN, so a diverged start counts as far.
    for (int g = 0; g < G; ++g) fr[g] = d2[g] <= P.tol2 ? fr[g] : vi{} + k;
  }
  for (int j = 0; j < D; ++j) std::memcpy(buf[j], &q[j][0], sizeof(float) * BLOCK);
  alignas(64) int32_t fb[BLOCK];
  std::memcpy(fb, fr, sizeof fb);
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < D; ++j) qo[i * D + j] = buf[j][i];
    far[i] = fb[i];
  }
}

// Blocks are dealt to `threads` workers in contiguous runs (every block costs the same).
template <int D>
static void run_all(const Params &P, const Config &c, const float *q0, int64_t n, float *q, int32_t *far,
                    int threads) {
  int64_t blocks = (n + BLOCK - 1) / BLOCK;
  auto work = [&](int64_t b0, int64_t b1) {
    for (int64_t b = b0; b < b1; ++b) {
      int64_t i = b * BLOCK;
      int m = (int)(n - i < BLOCK ? n - i : BLOCK);
      run_block<D>(P, c, q0 + i * D, q + i * D, far + i, m);
    }
  };
  int t = (int)(threads < blocks ? threads : blocks);
  if (t <= 1) return work(0, blocks);
  std::vector<std::thread> pool;
  for (int k = 1; k < t; ++k) pool.emplace_back(work, blocks * k / t, blocks * (k + 1) / t);
  work(0, blocks / t);
  for (auto &th : pool) th.join();
}

// The whole sweep of n starts; nullptr on success, else what was wrong.
const char *rollout(const float *pack, int64_t pack_len, const Config &c, const float *q0, int64_t n, float *q,
                    int32_t *far, int threads) {
  Params P;
  if (!unpack(pack, c, &P)) return "unsupported CPG shape for the native kernel";
  if (pack_len != pack_size(c)) return "packed parameters have the wrong length";
  switch (c.D) {
    case 2: run_all<2>(P, c, q0, n, q, far, threads); break;
    case 3: run_all<3>(P, c, q0, n, q, far, threads); break;
    case 4: run_all<4>(P, c, q0, n, q, far, threads); break;
    case 5: run_all<5>(P, c, q0, n, q, far, threads); break;
    case 6: run_all<6>(P, c, q0, n, q, far, threads); break;
    case 7: run_all<7>(P, c, q0, n, q, far, threads); break;
    case 8: run_all<8>(P, c, q0, n, q, far, threads); break;
    default: return "unsupported dimension for the native kernel";
  }
  return nullptr;
}

}  // namespace

namespace ffi = xla::ffi;

static ffi::Error RolloutImpl(ffi::Buffer<ffi::F32> pack, ffi::Buffer<ffi::F32> q0, ffi::ResultBuffer<ffi::F32> q,
                              ffi::ResultBuffer<ffi::S32> far, int64_t d, int64_t w, int64_t l1, int64_t l2,
                              int64_t base, int64_t n_base, int64_t m, int64_t method, int64_t n_ckpt,
                              int64_t every, int64_t threads) {
  Config c{(int)d, (int)w, (int)l1, (int)l2, (int)base, (int)n_base, (int)m, (int)method, (int)n_ckpt, (int)every};
  int64_t n = (int64_t)far->element_count();
  if ((int64_t)q0.element_count() != n * d || (int64_t)q->element_count() != n * d)
    return ffi::Error::InvalidArgument("starts must be [n, d] float32");
  const char *err = rollout(pack.typed_data(), (int64_t)pack.element_count(), c, q0.typed_data(), n,
                            q->typed_data(), far->typed_data(), (int)threads);
  return err ? ffi::Error::InvalidArgument(err) : ffi::Error::Success();
}

XLA_FFI_DEFINE_HANDLER_SYMBOL(CpgjaxRollout, RolloutImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Attr<int64_t>("d")
                                  .Attr<int64_t>("w")
                                  .Attr<int64_t>("l1")
                                  .Attr<int64_t>("l2")
                                  .Attr<int64_t>("base")
                                  .Attr<int64_t>("n_base")
                                  .Attr<int64_t>("m")
                                  .Attr<int64_t>("method")
                                  .Attr<int64_t>("n_ckpt")
                                  .Attr<int64_t>("every")
                                  .Attr<int64_t>("threads"));

