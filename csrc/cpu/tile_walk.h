// What the CPU blending passes share: the pixel footprint of a tile and of a
// Gaussian inside it, and gathering one Gaussian's blended channels.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <memory>
#include <type_traits>

#if defined(__SSE__) || defined(__x86_64__)
#include <immintrin.h>
#endif

#include "../core/bin.h"
#include "../core/blend.h"
#include "../core/camera.h"
#include "bits.h"
#include "clones.h"
#include "stages.h"

namespace gs3lam::cpu {

constexpr int kTilePixels = kTileSize * kTileSize;

// Tile lists visit Gaussians in depth order: fetch the record of the Gaussian
// this many entries ahead.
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
// The exact per-pixel test still decides.
struct LocalRange {
  int lx0, lx1, ly0, ly1;
};

// The footprint's half extents in x and y, the same for every tile: sqrt(limit
// cov_xx) and sqrt(limit cov_yy) (cov = conic^-1), often much less than the
// radius of its major axis. Negative when the Gaussian contributes nowhere.
struct HalfExtents {
  float x, y;
};

inline HalfExtents footprint_half_extents(Sym2 conic, float opacity, int radius) {
  const float limit = footprint_limit(opacity);
  if (!(limit >= 0.0f)) return {-1.0f, -1.0f};
  const float det = conic.a * conic.c - conic.b * conic.b;
  const float r = static_cast<float>(radius);
  return {footprint_half_extent(limit, conic.c / det, r),
          footprint_half_extent(limit, conic.a / det, r)};
}

inline LocalRange gaussian_range(const TileBox& b, float u, float v, HalfExtents e) {
  LocalRange l{0, 0, 0, 0};
  if (!(e.x >= 0.0f)) return l;  // contributes nowhere
  l.lx0 = static_cast<int>(std::max(std::ceil(u - e.x) - b.x0, 0.0f));
  l.lx1 = static_cast<int>(std::min(std::floor(u + e.x) - b.x0 + 1.0f, static_cast<float>(b.w)));
  l.ly0 = static_cast<int>(std::max(std::ceil(v - e.y) - b.y0, 0.0f));
  l.ly1 = static_cast<int>(std::min(std::floor(v + e.y) - b.y0 + 1.0f, static_cast<float>(b.h)));
  return l;
}

// Bits of the columns [lx0, lx1).
inline uint32_t column_mask(const LocalRange& l) {
  return l.lx0 >= l.lx1 ? 0u : ((1u << l.lx1) - 1u) & ~((1u << l.lx0) - 1u);
}

// Bit i set where v[i] > 0, for kLanes (a multiple of 4) floats.
template <int kLanes>
GS3LAM_INLINE uint32_t positive_mask(const float* v) {
#if defined(__SSE__) || defined(__x86_64__)
  const __m128 zero = _mm_setzero_ps();
  uint32_t mask = 0u;
  for (int i = 0; i < kLanes; i += 4)
    mask |= static_cast<uint32_t>(_mm_movemask_ps(_mm_cmpgt_ps(_mm_loadu_ps(v + i), zero))) << i;
  return mask;
#else
  uint32_t mask = 0u;
  for (int i = 0; i < kLanes; ++i) mask |= static_cast<uint32_t>(v[i] > 0.0f) << i;
  return mask;
#endif
}

// Alpha (0 = skipped) and exp(power) of one Gaussian at kLanes pixel centres
// of a tile row from column lx0 on, evaluated branch-free so the loop
// vectorises; returns the bit mask (tile columns) of pixels with alpha > 0.
template <int kLanes>
GS3LAM_INLINE uint32_t row_alphas_from(const TileBox& b, int lx0, float u, float dy, Sym2 conic,
                                       float opacity, float* __restrict__ alpha,
                                       float* __restrict__ gauss) {
#pragma omp simd
  for (int i = 0; i < kLanes; ++i) {
    const float dx = static_cast<float>(b.x0 + lx0 + i) - u;
    const AlphaSample s = gaussian_alpha(opacity, gaussian_power(conic, dx, dy));
    alpha[lx0 + i] = s.alpha;
    gauss[lx0 + i] = s.gauss;
  }
  return positive_mask<kLanes>(alpha + lx0) << lx0;
}

// Channels blended with the same weights: color (3), depth (1), features (C).
inline int blend_channels(const BlendInputs& in) {
  return 4 + in.n_features;
}

// Calls fn(std::integral_constant<int, K>{}) with K = n_ch for the channel
// counts the SLAM renders (colour and depth, with and without its 16
// features), so the tile kernels' channel loops have a fixed length and
// unroll into whole vectors; K = 0 (the count known at run time only) otherwise.
template <typename Fn>
inline void with_channel_count(int n_ch, Fn&& fn) {
  if (n_ch == 20)
    fn(std::integral_constant<int, 20>{});
  else if (n_ch == 4)
    fn(std::integral_constant<int, 4>{});
  else
    fn(std::integral_constant<int, 0>{});
}

// acc[c] += w * vals[c] for the n blended channels; kChannels > 0 fixes n.
template <int kChannels>
inline void add_weighted(float* __restrict__ acc, const float* __restrict__ vals, float w, int n) {
  if constexpr (kChannels > 0) {
#pragma omp simd
    for (int c = 0; c < kChannels; ++c) acc[c] += w * vals[c];
  } else {
    for (int c = 0; c < n; ++c) acc[c] += w * vals[c];
  }
}

// Floats whose first element starts a 64-byte cache line.
class LineAlignedFloats {
 public:
  static constexpr int kLineFloats = 16;
  static int round_up(int floats) { return (floats + kLineFloats - 1) / kLineFloats * kLineFloats; }
  // The first line start at or after p (p must have kLineFloats floats of slack).
  static float* align(float* p) {
    const uintptr_t at = reinterpret_cast<uintptr_t>(p) / sizeof(float);
    return p + (kLineFloats - at % kLineFloats) % kLineFloats;
  }
  explicit LineAlignedFloats(size_t count)
      : storage_(new float[count + kLineFloats]), data_(align(storage_.get())) {}
  float* data() const { return data_; }

 private:
  std::unique_ptr<float[]> storage_;
  float* data_;
};

// Fetch the cache lines of `floats` floats at p ahead of use (for writing when write).
inline void prefetch_lines(const float* p, int floats, bool write = false) {
#if defined(__GNUC__) || defined(__clang__)
  for (int i = 0; i < floats; i += LineAlignedFloats::kLineFloats)
    write ? __builtin_prefetch(p + i, 1) : __builtin_prefetch(p + i);
#endif
}

// What the blending passes read of each visible Gaussian, packed into one
// cache-line-aligned record: u, v, conic (3), opacity, the footprint's half
// extents (2, computed once here rather than per tile), then the blended
// channels. Tile lists visit Gaussians in depth order, i.e. randomly in
// memory, and the passes were bound by the latency of those loads: one record
// costs one or two cache misses instead of one per input array.
// The forward pass packs the records into a caller-owned buffer of
// buffer_floats() floats; the backward pass reads the same buffer again.
class PackedGaussians {
 public:
  static constexpr int kChannels = 8;  // offset of the blended channels
  static int stride(int n_features) {
    return LineAlignedFloats::round_up(kChannels + 4 + n_features);
  }
  // Room for the records plus the slack that aligns the first one to a cache line.
  static int64_t buffer_floats(int64_t n, int n_features) {
    return n * stride(n_features) + LineAlignedFloats::kLineFloats;
  }
  // The records in `buffer`, as pack() left them.
  PackedGaussians(const BlendInputs& in, float* buffer)
      : stride_(stride(in.n_features)), data_(LineAlignedFloats::align(buffer)) {}
  // Packs the records of the n Gaussians into `buffer`. Checks on the way that
  // every Gaussian's opacity, colour and features are finite: status gets the
  // InputStatus bits of those that are not.
  static void pack(const BlendInputs& in, int64_t n, float* buffer, int num_threads,
                   int32_t& status) {
#pragma omp parallel num_threads(num_threads)
    pack_shared(in, n, buffer, status);
  }
  // The same, shared by the threads of the enclosing parallel region, every one
  // of which must call it; status is complete after the region's next barrier.
  // Dynamic runs, so that a thread that came late (binning sorts on one thread
  // meanwhile) still gets an even share.
  static void pack_shared(const BlendInputs& in, int64_t n, float* buffer, int32_t& status) {
    const PackedGaussians packed(in, buffer);
    const int C = in.n_features;
    int32_t bad = 0;
#pragma omp for schedule(dynamic, 1024) nowait
    for (int64_t g = 0; g < n; ++g) {
      if (!all_finite(in.opacities + g, 1)) bad |= kBadOpacities;
      if (!all_finite(in.colors + 3 * g, 3)) bad |= kBadColors;
      if (C > 0 && !all_finite(in.features + static_cast<int64_t>(C) * g, C)) bad |= kBadFeatures;
      if (in.radii[g] <= 0) continue;  // culled: in no tile list, never read
      float* r = packed.data_ + g * packed.stride_;
      r[0] = in.means2d[2 * g];
      r[1] = in.means2d[2 * g + 1];
      for (int c = 0; c < 3; ++c) r[2 + c] = in.conics[3 * g + c];
      r[5] = in.opacities[g];
      const HalfExtents e = footprint_half_extents({r[2], r[3], r[4]}, r[5], in.radii[g]);
      r[6] = e.x;
      r[7] = e.y;
      for (int c = 0; c < 3; ++c) r[kChannels + c] = in.colors[3 * g + c];
      r[kChannels + 3] = in.depths[g];
      const float* f = in.features + static_cast<int64_t>(C) * g;
      for (int c = 0; c < C; ++c) r[kChannels + 4 + c] = f[c];
    }
    if (bad != 0) {
#pragma omp atomic
      status |= bad;
    }
  }
  const float* record(int32_t g) const { return data_ + static_cast<int64_t>(g) * stride_; }
  void prefetch(int32_t g) const { prefetch_lines(record(g), stride_); }

 private:
  int stride_;
  float* data_;
};

// One Gaussian of a tile's list, as the blending passes read it.
struct TileGaussian {
  float u, v;  // 2D mean
  Sym2 conic;
  float opacity;
  LocalRange range;   // its pixels in this tile
  uint32_t span;      // column bits of range
  const float* vals;  // its blended channels (color, depth, features)
};

inline TileGaussian load_tile_gaussian(const PackedGaussians& packed, const TileBox& b, int32_t g) {
  const float* r = packed.record(g);
  TileGaussian t;
  t.u = r[0];
  t.v = r[1];
  t.conic = {r[2], r[3], r[4]};
  t.opacity = r[5];
  t.range = gaussian_range(b, t.u, t.v, {r[6], r[7]});
  t.span = column_mask(t.range);
  t.vals = r + PackedGaussians::kChannels;
  return t;
}

// Half tile rows: lanes [0, 8) are the bits of kLowHalfRow, lanes [8, 16) the others.
// (The half's offset stays a compile-time constant at each call: a run-time
// offset made both passes 4-7 % slower.)
constexpr int kHalfRow = kTileSize / 2;
constexpr uint32_t kLowHalfRow = (1u << kHalfRow) - 1u;

// One Gaussian's alphas and exp(power) on the tile rows it reaches, and per
// row the bits of the pixels with alpha > 0 (valid on the rows evaluated).
struct GaussianRows {
  // Per pixel (ly * kTileSize + lx); zeroed once, so unevaluated lanes stay finite.
  float alpha[kTilePixels] = {};
  float gauss[kTilePixels] = {};
  uint32_t bits[kTileSize] = {};
};

template <int kLanes>
GS3LAM_INLINE void evaluate_rows_from(const TileBox& b, int lx0, const TileGaussian& tg,
                                      const uint32_t* row_active, GaussianRows& r) {
  for (int ly = tg.range.ly0; ly < tg.range.ly1; ++ly) {
    if (!(row_active[ly] & tg.span)) continue;
    const float dy = static_cast<float>(b.y0 + ly) - tg.v;
    r.bits[ly] = row_alphas_from<kLanes>(b, lx0, tg.u, dy, tg.conic, tg.opacity,
                                         r.alpha + ly * kTileSize, r.gauss + ly * kTileSize);
  }
}

// Evaluates tg on the rows of its range where row_active has pixels of its
// span, over the span's half row when it lies in one half, else all 16
// columns. All rows are evaluated before any is blended: their exponentials
// then overlap, instead of each waiting behind the data-dependent branches
// that blend the row before it (blending ran about 20 % faster, its backward
// about 10 %).
GS3LAM_INLINE void evaluate_rows(const TileBox& b, const TileGaussian& tg,
                                 const uint32_t* row_active, GaussianRows& r) {
  if ((tg.span & ~kLowHalfRow) == 0u)
    evaluate_rows_from<kHalfRow>(b, 0, tg, row_active, r);
  else if ((tg.span & kLowHalfRow) == 0u)
    evaluate_rows_from<kHalfRow>(b, kHalfRow, tg, row_active, r);
  else
    evaluate_rows_from<kTileSize>(b, 0, tg, row_active, r);
}

}  // namespace gs3lam::cpu
