// What the CPU blending passes share: the pixel footprint of a tile and of a
// Gaussian inside it, and gathering one Gaussian's blended channels.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>

#if defined(__SSE__) || defined(__x86_64__)
#include <immintrin.h>
#endif

#include "../core/bin.h"
#include "../core/blend.h"
#include "../core/camera.h"
#include "stages.h"

namespace gs3lam::cpu {

constexpr int kTilePixels = kTileSize * kTileSize;

// Per-tile kernels are compiled twice on x86-64 Linux with GCC, for AVX2
// machines and for the baseline; the loader picks one at start-up, so a
// portable wheel still runs at AVX2 speed.
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define GS3LAM_TILE_KERNEL __attribute__((target_clones("avx2", "default")))
#else
#define GS3LAM_TILE_KERNEL
#endif

// Tile lists visit Gaussians in depth order, i.e. randomly in memory: fetch
// the data of the Gaussian this many entries ahead.
constexpr int kPrefetchDistance = 8;

struct TileBox {
  int x0, y0, w, h;  // first pixel and size (edge tiles are smaller)
};

inline TileBox tile_box(const Camera& cam, int64_t tile) {
  const int tx = static_cast<int>(tile % cam.tiles_x()),
            ty = static_cast<int>(tile / cam.tiles_x());
  TileBox b;
  b.x0 = tx * kTileSize;
  b.y0 = ty * kTileSize;
  b.w = std::min(kTileSize, cam.width - b.x0);
  b.h = std::min(kTileSize, cam.height - b.y0);
  return b;
}

// Pixels of the tile that may lie inside the Gaussian's footprint (the
// ellipse of core/bin.h: 3 sigma, or less where alpha would fall below 1/255),
// as local half-open ranges [lx0, lx1) x [ly0, ly1); empty when lx0 >= lx1.
// The ellipse's half extents are sqrt(limit cov_xx) and sqrt(limit cov_yy)
// (cov = conic^-1), often much less than the radius of its major axis; the
// exact per-pixel test still decides.
struct LocalRange {
  int lx0, lx1, ly0, ly1;
};

inline LocalRange gaussian_range(const TileBox& b, float u, float v, int radius, Sym2 conic,
                                 float opacity) {
  const float det = conic.a * conic.c - conic.b * conic.b;
  const float limit = footprint_limit(opacity);
  const float r = static_cast<float>(radius);
  LocalRange l{0, 0, 0, 0};
  if (!(limit >= 0.0f)) return l;  // contributes nowhere
  const float ex = footprint_half_extent(limit, conic.c / det, r);
  const float ey = footprint_half_extent(limit, conic.a / det, r);
  l.lx0 = static_cast<int>(std::max(std::ceil(u - ex) - b.x0, 0.0f));
  l.lx1 = static_cast<int>(std::min(std::floor(u + ex) - b.x0 + 1.0f, static_cast<float>(b.w)));
  l.ly0 = static_cast<int>(std::max(std::ceil(v - ey) - b.y0, 0.0f));
  l.ly1 = static_cast<int>(std::min(std::floor(v + ey) - b.y0 + 1.0f, static_cast<float>(b.h)));
  return l;
}

// Bits of the columns [lx0, lx1).
inline uint32_t column_mask(const LocalRange& l) {
  return l.lx0 >= l.lx1 ? 0u : ((1u << l.lx1) - 1u) & ~((1u << l.lx0) - 1u);
}

// Bit lx set where v[lx] > 0, for the 16 floats of a tile row.
inline uint32_t positive_mask(const float* v) {
#if defined(__SSE__) || defined(__x86_64__)
  const __m128 zero = _mm_setzero_ps();
  uint32_t mask = 0u;
  for (int i = 0; i < kTileSize; i += 4)
    mask |= static_cast<uint32_t>(_mm_movemask_ps(_mm_cmpgt_ps(_mm_loadu_ps(v + i), zero))) << i;
  return mask;
#else
  uint32_t mask = 0u;
  for (int lx = 0; lx < kTileSize; ++lx) mask |= static_cast<uint32_t>(v[lx] > 0.0f) << lx;
  return mask;
#endif
}

// Alpha (0 = skipped) and exp(power) of one Gaussian at the 16 pixel centres
// of a tile row, evaluated branch-free so the loop vectorises; returns the bit
// mask of pixels with alpha > 0.
inline uint32_t row_alphas(const TileBox& b, float u, float dy, Sym2 conic, float opacity,
                           float* __restrict__ alpha, float* __restrict__ gauss) {
#pragma omp simd
  for (int lx = 0; lx < kTileSize; ++lx) {
    const float dx = static_cast<float>(b.x0 + lx) - u;
    const AlphaSample s = gaussian_alpha(opacity, gaussian_power(conic, dx, dy));
    alpha[lx] = s.alpha;
    gauss[lx] = s.gauss;
  }
  return positive_mask(alpha);
}

inline int lowest_bit(uint32_t m) {
#if defined(__GNUC__) || defined(__clang__)
  return __builtin_ctz(m);
#else
  int i = 0;
  while (!(m & 1u)) m >>= 1, ++i;
  return i;
#endif
}

// One Gaussian of a tile's list, as the blending passes read it.
struct TileGaussian {
  float u, v;  // 2D mean
  Sym2 conic;
  float opacity;
  LocalRange range;  // its pixels in this tile
  uint32_t span;     // column bits of range
};

inline TileGaussian load_tile_gaussian(const BlendInputs& in, const TileBox& b, int32_t g) {
  TileGaussian t;
  t.u = in.means2d[2 * g];
  t.v = in.means2d[2 * g + 1];
  t.conic = {in.conics[3 * g], in.conics[3 * g + 1], in.conics[3 * g + 2]};
  t.opacity = in.opacities[g];
  t.range = gaussian_range(b, t.u, t.v, in.radii[g], t.conic, t.opacity);
  t.span = column_mask(t.range);
  return t;
}

// Channels blended with the same weights: color (3), depth (1), features (C).
inline int blend_channels(const BlendInputs& in) {
  return 4 + in.n_features;
}

inline void gather_channels(const BlendInputs& in, int32_t g, float* vals) {
  vals[0] = in.colors[3 * g];
  vals[1] = in.colors[3 * g + 1];
  vals[2] = in.colors[3 * g + 2];
  vals[3] = in.depths[g];
  const float* f = in.features + static_cast<int64_t>(in.n_features) * g;
  for (int c = 0; c < in.n_features; ++c) vals[4 + c] = f[c];
}

inline void prefetch_gaussian(const BlendInputs& in, int32_t g) {
#if defined(__GNUC__) || defined(__clang__)
  __builtin_prefetch(in.means2d + 2 * g);
  __builtin_prefetch(in.conics + 3 * g);
  __builtin_prefetch(in.opacities + g);
  __builtin_prefetch(in.radii + g);
  __builtin_prefetch(in.colors + 3 * g);
  __builtin_prefetch(in.depths + g);
  const float* f = in.features + static_cast<int64_t>(in.n_features) * g;
  for (int c = 0; c < in.n_features; c += 16) __builtin_prefetch(f + c);
#endif
}

}  // namespace gs3lam::cpu
