#include "../core/blend_backward.h"

#include <algorithm>
#include <cstring>
#include <memory>
#include <vector>

#include "parallel.h"
#include "tile_walk.h"

namespace gs3lam::cpu {

namespace {

// Per-Gaussian gradient slots in a thread's buffer: mean2d (2), conic (3),
// opacity (1), depth, color (3), features (C). Depth comes before color, unlike
// in the blended channels, so that the pose-only pass (geometry and depth)
// needs only the first kLaneSumRows slots.
constexpr int kSlotMean = 0, kSlotConic = 2, kSlotOpacity = 5, kSlotDepth = 6, kSlotColor = 7,
              kSlotFeatures = 10;

// The slot of blended channel c (color 0-2, depth 3, features from 4).
GS3LAM_INLINE int channel_slot(int c) {
  return c < 3 ? kSlotColor + c : c == 3 ? kSlotDepth : kSlotFeatures + (c - 4);
}

// Per-thread buffers are N x stride floats each; beyond this budget fewer
// threads share the work rather than the memory growing with the core count.
constexpr double kBufferBudgetBytes = 1024.0 * 1024.0 * 1024.0;

struct BackwardScratch {
  std::vector<float> up_ch;  // [n_ch, 256] dL/d(channel), channel-major; 0 outside the tile
  float T[kTilePixels], T_final[kTilePixels], alpha_minus_bg[kTilePixels];
  // dL/d(channels) . (blend of the channels behind the current entry): all the
  // backward needs of that blend, so it is kept as one number per pixel.
  float behind[kTilePixels];
  int32_t last[kTilePixels];
  int order[kTilePixels];          // tile pixels by decreasing n_contrib
  uint32_t row_active[kTileSize];  // bit lx: pixel's list reaches the current entry
  GaussianRows rows;               // the current Gaussian's alphas
  // The current Gaussian's gradient per lane of a tile row, one row of 16
  // lanes per gradient slot (the slot layout above, padded to the slot
  // stride): summed into its slot when the Gaussian is done.
  float* d_lanes;
  double background[3];
};

// out[j] += the sum of the kTileSize floats of row j of `lanes` (rows of
// kTileSize floats), for j in [0, n_rows), n_rows a multiple of kLaneSumRows.
// With GCC's vector types, eight rows are summed at once by a transposing
// tree of pairwise sums that ends in one vector of the eight totals, in
// place of a horizontal sum per row (those were a tenth of this pass).
constexpr int kLaneSumRows = 8;
#if defined(__GNUC__) && !defined(__clang__)
// The helpers are always inlined, so no vector crosses a call: the ABI note
// GCC gives for 32-byte vectors in the baseline clone does not apply (it is
// issued when the clones are emitted at the end of the file, hence no pop).
#pragma GCC diagnostic ignored "-Wpsabi"
typedef float Float8 __attribute__((vector_size(32)));
typedef int Int8 __attribute__((vector_size(32)));

GS3LAM_INLINE Float8 load8(const float* p) {
  Float8 v;
  std::memcpy(&v, p, sizeof v);
  return v;
}

// [a0+a1, a2+a3, b0+b1, b2+b3 | a4+a5, a6+a7, b4+b5, b6+b7]: within each half
// of 4 lanes, as one AVX shuffle pair does it.
GS3LAM_INLINE Float8 pair_sums(Float8 a, Float8 b) {
  return __builtin_shuffle(a, b, Int8{0, 2, 8, 10, 4, 6, 12, 14}) +
         __builtin_shuffle(a, b, Int8{1, 3, 9, 11, 5, 7, 13, 15});
}

GS3LAM_INLINE void add_lane_sums(const float* lanes, int n_rows, float* out) {
  static_assert(kTileSize == 16, "two vectors of 8 per row");
  for (int r = 0; r < n_rows; r += kLaneSumRows) {
    Float8 v[kLaneSumRows];
    for (int j = 0; j < kLaneSumRows; ++j) {
      const float* row = lanes + (r + j) * kTileSize;
      v[j] = load8(row) + load8(row + 8);
    }
    // Lanes 0-3 of q0 hold rows 0-3 summed over lanes 0-3 of v, lanes 4-7 over lanes 4-7.
    const Float8 q0 = pair_sums(pair_sums(v[0], v[1]), pair_sums(v[2], v[3]));
    const Float8 q1 = pair_sums(pair_sums(v[4], v[5]), pair_sums(v[6], v[7]));
    const Float8 totals = __builtin_shuffle(q0, q1, Int8{0, 1, 2, 3, 8, 9, 10, 11}) +
                          __builtin_shuffle(q0, q1, Int8{4, 5, 6, 7, 12, 13, 14, 15});
    const Float8 sum = load8(out + r) + totals;
    std::memcpy(out + r, &sum, sizeof sum);
  }
}
#else
GS3LAM_INLINE void add_lane_sums(const float* lanes, int n_rows, float* out) {
  for (int j = 0; j < n_rows; ++j) {
    float sum = 0.0f;
    for (int lx = 0; lx < kTileSize; ++lx) sum += lanes[j * kTileSize + lx];
    out[j] += sum;
  }
}
#endif

// One tile row's share of the backward for the Gaussian tg: lanes [lx0, lx0 +
// kLanes) of row ly, of which those in `on` take it (the others get zero
// weight). Adds to the per-lane gradient sums in s.
template <int kChannels, int kLanes>
GS3LAM_INLINE void backward_row(BackwardScratch& s, const TileBox& b, const TileGaussian& tg,
                                int ly, int lx0, uint32_t on, float dy, const float* up_ch,
                                int n_ch_run, int ch0, int ch1) {
  const int n_ch = kChannels > 0 ? kChannels : n_ch_run;
  const float* vals = tg.vals;
  const float opacity = tg.opacity;
  const Sym2 conic = tg.conic;
  const int row = ly * kTileSize + lx0;
  float* T = s.T + row;
  float* behind = s.behind + row;
  const float* T_final = s.T_final + row;
  const float* alpha_minus_bg = s.alpha_minus_bg + row;
  const float* g_row = up_ch + row;
  const float* alpha_row = s.rows.alpha + row;
  const float* gauss_row = s.rows.gauss + row;
  float lane[kLanes], weight[kLanes], vals_dot_g[kLanes];
  // Lane flags as 0/1 floats: bools would keep GCC from vectorising.
#pragma omp simd
  for (int i = 0; i < kLanes; ++i) {
    lane[i] = static_cast<float>((on >> (lx0 + i)) & 1u);
    const float alpha = alpha_row[i] * lane[i];
    T[i] /= 1.0f - alpha;  // other lanes: T / 1, unchanged
    weight[i] = alpha * T[i];
  }
  // Four partial sums over the channels: one chain of n_ch dependent adds
  // per lane was the hottest line of this pass.
  float partial[4][kLanes] = {};
  int c = 0;
  for (; c + 4 <= n_ch; c += 4)
    for (int j = 0; j < 4; ++j) {
      const float* g = g_row + (c + j) * kTilePixels;
      const float v = vals[c + j];
#pragma omp simd
      for (int i = 0; i < kLanes; ++i) partial[j][i] += v * g[i];
    }
  for (; c < n_ch; ++c) {
    const float* g = g_row + c * kTilePixels;
    const float v = vals[c];
#pragma omp simd
    for (int i = 0; i < kLanes; ++i) partial[0][i] += v * g[i];
  }
#pragma omp simd
  for (int i = 0; i < kLanes; ++i)
    vals_dot_g[i] = (partial[0][i] + partial[1][i]) + (partial[2][i] + partial[3][i]);
  for (int c = ch0; c < ch1; ++c) {
    const float* g = g_row + c * kTilePixels;
    float* d = s.d_lanes + channel_slot(c) * kTileSize + lx0;
#pragma omp simd
    for (int i = 0; i < kLanes; ++i) d[i] += weight[i] * g[i];
  }
#pragma omp simd
  for (int i = 0; i < kLanes; ++i) {
    const float alpha = alpha_row[i] * lane[i];
    const float one_minus = 1.0f - alpha;
    const float d_alpha =
        (vals_dot_g[i] - behind[i]) * T[i] + alpha_minus_bg[i] * T_final[i] / one_minus;
    behind[i] = lane[i] > 0.0f ? alpha * vals_dot_g[i] + one_minus * behind[i] : behind[i];
    const float dx = static_cast<float>(b.x0 + lx0 + i) - tg.u;
    const AlphaGradient ag =
        alpha_backward(opacity, gauss_row[i], conic, dx, dy, lane[i] > 0.0f ? d_alpha : 0.0f);
    float* d = s.d_lanes + lx0 + i;
    d[(kSlotMean + 0) * kTileSize] += ag.mean2d.x;
    d[(kSlotMean + 1) * kTileSize] += ag.mean2d.y;
    d[(kSlotConic + 0) * kTileSize] += ag.conic.a;
    d[(kSlotConic + 1) * kTileSize] += ag.conic.b;
    d[(kSlotConic + 2) * kTileSize] += ag.conic.c;
    d[kSlotOpacity * kTileSize] += ag.opacity;
  }
}

// One tile, back to front over its list, Gaussians outer; the 16 pixels of a
// tile row (8 when half a row holds those taking the Gaussian) are updated
// together (lanes that do not take the Gaussian get zero
// weight), so the per-pixel work vectorises. The transmittance is recovered by
// division (T_before = T_after / (1 - alpha)).
// kChannels: the channel count when fixed at compile time (with_channel_count).
template <int kChannels>
GS3LAM_CLONED void blend_tile_backward(const Camera& cam, const BlendInputs& in,
                                       const PackedGaussians& packed, const float* transmittance,
                                       const int32_t* n_contrib, const BlendGradients& up,
                                       bool geometry_only, int64_t tile, int stride, float* grads,
                                       BackwardScratch& s) {
  const int n_ch = kChannels > 0 ? kChannels : blend_channels(in);
  const int C = in.n_features;
  const TileBox b = tile_box(cam, tile);
  float* const up_ch = s.up_ch.data();
  std::fill(s.up_ch.begin(), s.up_ch.end(), 0.0f);
  for (int p = 0; p < kTilePixels; ++p) {
    s.T[p] = s.T_final[p] = 1.0f;
    s.behind[p] = s.alpha_minus_bg[p] = 0.0f;
  }
  int n_pix = 0;
  for (int ly = 0; ly < b.h; ++ly)
    for (int lx = 0; lx < b.w; ++lx) {
      const int p = ly * kTileSize + lx;
      const int64_t pix = static_cast<int64_t>(b.y0 + ly) * cam.width + (b.x0 + lx);
      float g[3];
      for (int c = 0; c < 3; ++c) up_ch[c * kTilePixels + p] = g[c] = up.color[3 * pix + c];
      up_ch[3 * kTilePixels + p] = up.depth[pix];
      for (int c = 0; c < C; ++c) up_ch[(4 + c) * kTilePixels + p] = up.features[C * pix + c];
      s.T[p] = s.T_final[p] = transmittance[pix];
      const float bg_dot =
          g[0] * in.background[0] + g[1] * in.background[1] + g[2] * in.background[2];
      // color += T_final * bg and alpha = 1 - T_final both depend on every alpha.
      s.alpha_minus_bg[p] = up.alpha[pix] - bg_dot;
      if (!geometry_only)
        for (int c = 0; c < 3; ++c) s.background[c] += static_cast<double>(s.T_final[p]) * g[c];
      s.last[p] = n_contrib[pix];
      s.order[n_pix++] = p;
    }
  const int32_t* last = s.last;
  std::sort(s.order, s.order + n_pix, [last](int a, int c) { return last[a] > last[c]; });
  for (int ly = 0; ly < kTileSize; ++ly) s.row_active[ly] = 0u;
  // Channels whose gradient is accumulated: all, or only depth (z feeds the pose).
  const int ch0 = geometry_only ? 3 : 0, ch1 = geometry_only ? 4 : n_ch;
  // Slots summed per Gaussian: whole groups of kLaneSumRows up to the last one accumulated.
  const int used_slots = geometry_only ? kSlotDepth + 1 : kSlotFeatures + C;
  const int summed_slots = (used_slots + kLaneSumRows - 1) / kLaneSumRows * kLaneSumRows;
  // A pixel joins once k drops below its n_contrib, and then stays.
  int next_join = 0;
  const int64_t begin = in.tile_starts[tile];
  const int32_t max_last = n_pix > 0 ? last[s.order[0]] : 0;
  for (int64_t k = max_last - 1; k >= 0; --k) {
    for (; next_join < n_pix && last[s.order[next_join]] > k; ++next_join) {
      const int p = s.order[next_join];
      s.row_active[p / kTileSize] |= 1u << (p % kTileSize);
    }
    if (k >= kPrefetchDistance) {
      const int32_t ahead = in.sorted_ids[begin + k - kPrefetchDistance];
      packed.prefetch(ahead);
      prefetch_lines(grads + static_cast<size_t>(ahead) * stride, stride, true);
    }
    const int32_t gid = in.sorted_ids[begin + k];
    const TileGaussian tg = load_tile_gaussian(packed, b, gid);
    evaluate_rows(b, tg, s.row_active, s.rows);
    bool touched = false;
    for (int ly = tg.range.ly0; ly < tg.range.ly1; ++ly) {
      // bits[ly] is stale on rows evaluate_rows skipped, where row_active & span is 0.
      const uint32_t on = s.row_active[ly] & tg.span & s.rows.bits[ly];
      if (!on) continue;
      const float dy = static_cast<float>(b.y0 + ly) - tg.v;
      if (!touched) {
        std::fill_n(s.d_lanes, summed_slots * kTileSize, 0.0f);
        touched = true;
      }
      // Half a row when its pixels all lie in one half.
      if ((on & ~kLowHalfRow) == 0u)
        backward_row<kChannels, kHalfRow>(s, b, tg, ly, 0, on, dy, up_ch, n_ch, ch0, ch1);
      else if ((on & kLowHalfRow) == 0u)
        backward_row<kChannels, kHalfRow>(s, b, tg, ly, kHalfRow, on, dy, up_ch, n_ch, ch0, ch1);
      else
        backward_row<kChannels, kTileSize>(s, b, tg, ly, 0, on, dy, up_ch, n_ch, ch0, ch1);
    }
    if (!touched) continue;
    add_lane_sums(s.d_lanes, summed_slots, grads + static_cast<size_t>(gid) * stride);
  }
}

// Splits the tiles into `parts` runs of consecutive tiles with about equal
// work: part i is [bounds[i], bounds[i + 1]). A tile's work is taken as the
// length of its pixels' lists (their n_contrib) plus a fixed share. Unlike a
// dynamic schedule the split does not depend on timing, so the per-thread
// sums stay deterministic; unlike interleaved tiles, neighbouring tiles (which
// share most of their Gaussians) stay with one thread and its cache.
std::vector<int64_t> balanced_tile_runs(const Camera& cam, const int32_t* n_contrib, int parts) {
  const int64_t n_tiles = static_cast<int64_t>(cam.tiles_x()) * cam.tiles_y();
  std::vector<double> done(static_cast<size_t>(n_tiles) + 1, 0.0);  // work of tiles before t
  for (int64_t t = 0; t < n_tiles; ++t) {
    const TileBox b = tile_box(cam, t);
    double work = kTilePixels;
    for (int ly = 0; ly < b.h; ++ly)
      for (int lx = 0; lx < b.w; ++lx)
        work += n_contrib[static_cast<int64_t>(b.y0 + ly) * cam.width + b.x0 + lx];
    done[t + 1] = done[t] + work;
  }
  std::vector<int64_t> bounds(static_cast<size_t>(parts) + 1, n_tiles);
  bounds[0] = 0;
  for (int i = 1; i < parts; ++i) {
    const double target = done[n_tiles] * i / parts;
    bounds[i] = std::lower_bound(done.begin(), done.end(), target) - done.begin();
  }
  return bounds;
}

}  // namespace

// Each thread accumulates per-Gaussian gradients into its own buffer (static
// schedule, so the sums are deterministic); the buffers are reduced in thread
// order at the end. No atomics in the hot loop.
void blend_backward(const Camera& cam, int64_t n, const BlendInputs& in, float* packed_buffer,
                    const float* transmittance, const int32_t* n_contrib, const BlendGradients& up,
                    const BlendInputGradients& out, int num_threads) {
  const int n_ch = blend_channels(in);
  const int C = in.n_features;
  // Whole cache lines per slot: a slot update touches as few lines as possible.
  const int stride = LineAlignedFloats::round_up(kSlotFeatures + C);
  const double per_thread = static_cast<double>(std::max<int64_t>(n, 1)) * stride * sizeof(float);
  const int threads =
      std::max(1, std::min(num_threads, static_cast<int>(kBufferBudgetBytes / per_thread)));
  // Left uninitialised here and zeroed by the team in parallel (each thread
  // first-touches its own buffer when the team is complete), instead of one
  // thread clearing them all.
  const size_t per_buffer = static_cast<size_t>(n) * stride;
  const LineAlignedFloats buffer_lines(static_cast<size_t>(threads) * per_buffer);
  float* const buffers = buffer_lines.data();
  std::vector<double> bg_partial(static_cast<size_t>(threads) * 3, 0.0);
  const PackedGaussians packed(in, packed_buffer);  // as the forward pass packed it
  const std::vector<int64_t> runs = balanced_tile_runs(cam, n_contrib, threads);

#pragma omp parallel num_threads(threads)
  {
    const int me = thread_index();
#pragma omp for schedule(static, 1)
    for (int t = 0; t < threads; ++t) std::fill_n(buffers + t * per_buffer, per_buffer, 0.0f);
    BackwardScratch scratch;
    scratch.up_ch.resize(static_cast<size_t>(kTilePixels) * n_ch);
    const LineAlignedFloats d_lanes(static_cast<size_t>(stride) * kTileSize);
    scratch.d_lanes = d_lanes.data();
    for (double& v : scratch.background) v = 0.0;
    float* grads = buffers + me * per_buffer;
#pragma omp for schedule(static, 1)
    for (int part = 0; part < threads; ++part)
      for (int64_t tile = runs[part]; tile < runs[part + 1]; ++tile)
        with_channel_count(n_ch, [&](auto k) {
          blend_tile_backward<decltype(k)::value>(cam, in, packed, transmittance, n_contrib, up,
                                                  out.geometry_only, tile, stride, grads, scratch);
        });
    for (int c = 0; c < 3; ++c) bg_partial[3 * me + c] = scratch.background[c];
  }

  // Reduce into thread 0's buffer, in thread order.
#pragma omp parallel for schedule(static) num_threads(num_threads)
  for (int64_t i = 0; i < n; ++i) {
    float* s = buffers + static_cast<size_t>(i) * stride;
    for (int t = 1; t < threads; ++t) {
      const float* slot = buffers + t * per_buffer + static_cast<size_t>(i) * stride;
      for (int c = 0; c < stride; ++c) s[c] += slot[c];
    }
    out.means2d[2 * i] = s[kSlotMean];
    out.means2d[2 * i + 1] = s[kSlotMean + 1];
    for (int c = 0; c < 3; ++c) out.conics[3 * i + c] = s[kSlotConic + c];
    out.depths[i] = s[kSlotDepth];
    if (out.geometry_only) continue;
    out.opacities[i] = s[kSlotOpacity];
    for (int c = 0; c < 3; ++c) out.colors[3 * i + c] = s[kSlotColor + c];
    for (int c = 0; c < C; ++c)
      out.features[static_cast<int64_t>(C) * i + c] = s[kSlotFeatures + c];
  }
  if (out.geometry_only) return;
  for (int c = 0; c < 3; ++c) {
    double sum = 0.0;
    for (int t = 0; t < threads; ++t) sum += bg_partial[3 * t + c];
    out.background[c] = static_cast<float>(sum);
  }
}

}  // namespace gs3lam::cpu
