#include "../core/blend_backward.h"

#include <algorithm>
#include <memory>
#include <vector>

#include "parallel.h"
#include "tile_walk.h"

namespace gs3lam::cpu {

namespace {

// Per-Gaussian gradient slots in a thread's buffer: mean2d (2), conic (3),
// opacity (1), then the blended channels (color 3, depth 1, features C).
constexpr int kSlotMean = 0, kSlotConic = 2, kSlotOpacity = 5, kSlotChannels = 6;

// Per-thread buffers are N x stride floats each; beyond this budget fewer
// threads share the work rather than the memory growing with the core count.
constexpr double kBufferBudgetBytes = 1024.0 * 1024.0 * 1024.0;

struct BackwardScratch {
  std::vector<float> up_ch;  // [256, n_ch] dL/d(channel) per pixel
  std::vector<float> d_vals;
  float T[kTilePixels], T_final[kTilePixels], alpha_minus_bg[kTilePixels];
  // dL/d(channels) . (blend of the channels behind the current entry): all the
  // backward needs of that blend, so it is kept as one number per pixel.
  float behind[kTilePixels];
  int32_t last[kTilePixels];
  int order[kTilePixels];          // tile pixels by decreasing n_contrib
  uint32_t row_active[kTileSize];  // bit lx: pixel's list reaches the current entry
  float alpha_row[kTileSize], gauss_row[kTileSize];
  double background[3];
};

// One tile, back to front over its list, Gaussians outer and pixels inner;
// the transmittance is recovered by division (T_before = T_after / (1 - alpha)).
GS3LAM_TILE_KERNEL void blend_tile_backward(const Camera& cam, const BlendInputs& in,
                                            const PackedGaussians& packed,
                                            const float* transmittance, const int32_t* n_contrib,
                                            const BlendGradients& up, bool geometry_only,
                                            int64_t tile, int stride, float* grads,
                                            BackwardScratch& s) {
  const int n_ch = blend_channels(in);
  const int C = in.n_features;
  const TileBox b = tile_box(cam, tile);
  int n_pix = 0;
  for (int ly = 0; ly < b.h; ++ly)
    for (int lx = 0; lx < b.w; ++lx) {
      const int p = ly * kTileSize + lx;
      const int64_t pix = static_cast<int64_t>(b.y0 + ly) * cam.width + (b.x0 + lx);
      float* g = s.up_ch.data() + static_cast<size_t>(p) * n_ch;
      for (int c = 0; c < 3; ++c) g[c] = up.color[3 * pix + c];
      g[3] = up.depth[pix];
      for (int c = 0; c < C; ++c) g[4 + c] = up.features[C * pix + c];
      s.T[p] = s.T_final[p] = transmittance[pix];
      s.behind[p] = 0.0f;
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
    const float* vals = tg.vals;
    const float u = tg.u, v = tg.v, opacity = tg.opacity;
    const Sym2 conic = tg.conic;
    const LocalRange& l = tg.range;
    const uint32_t span = tg.span;
    bool touched = false;
    float d_mean[2] = {0.f, 0.f}, d_conic[3] = {0.f, 0.f, 0.f}, d_opacity = 0.f;
    // The row/bit walk is written out here and in blend.cpp on purpose: a shared
    // helper taking a lambda measured 20 % slower (it was not inlined into the
    // AVX2 clone).
    for (int ly = l.ly0; ly < l.ly1; ++ly) {
      uint32_t todo = s.row_active[ly] & span;
      if (!todo) continue;
      const float dy = static_cast<float>(b.y0 + ly) - v;
      todo &= row_alphas(b, u, dy, conic, opacity, s.alpha_row, s.gauss_row);
      while (todo) {
        const int lx = lowest_bit(todo);
        todo &= todo - 1u;
        const int p = ly * kTileSize + lx;
        const float dx = static_cast<float>(b.x0 + lx) - u;
        const float alpha = s.alpha_row[lx];
        if (!touched) {
          std::fill(s.d_vals.begin(), s.d_vals.end(), 0.0f);
          touched = true;
        }
        const float one_minus = 1.0f - alpha;
        s.T[p] /= one_minus;
        const float w = alpha * s.T[p];
        const float* g = s.up_ch.data() + static_cast<size_t>(p) * n_ch;
        if (geometry_only) {
          s.d_vals[3] += w * g[3];  // the depth channel: z feeds the pose gradient
        } else {
          for (int c = 0; c < n_ch; ++c) s.d_vals[c] += w * g[c];
        }
        float vals_dot_g = 0.0f;
        for (int c = 0; c < n_ch; ++c) vals_dot_g += vals[c] * g[c];
        const float d_alpha =
            (vals_dot_g - s.behind[p]) * s.T[p] + s.alpha_minus_bg[p] * s.T_final[p] / one_minus;
        s.behind[p] = alpha * vals_dot_g + one_minus * s.behind[p];
        const AlphaGradient ag = alpha_backward(opacity, s.gauss_row[lx], conic, dx, dy, d_alpha);
        d_mean[0] += ag.mean2d.x;
        d_mean[1] += ag.mean2d.y;
        d_conic[0] += ag.conic.a;
        d_conic[1] += ag.conic.b;
        d_conic[2] += ag.conic.c;
        d_opacity += ag.opacity;
      }
    }
    if (!touched) continue;
    float* slot = grads + static_cast<size_t>(gid) * stride;
    slot[kSlotMean] += d_mean[0];
    slot[kSlotMean + 1] += d_mean[1];
    for (int c = 0; c < 3; ++c) slot[kSlotConic + c] += d_conic[c];
    slot[kSlotOpacity] += d_opacity;
    if (geometry_only) {
      slot[kSlotChannels + 3] += s.d_vals[3];
    } else {
      for (int c = 0; c < n_ch; ++c) slot[kSlotChannels + c] += s.d_vals[c];
    }
  }
}

}  // namespace

// Each thread accumulates per-Gaussian gradients into its own buffer (static
// schedule, so the sums are deterministic); the buffers are reduced in thread
// order at the end. No atomics in the hot loop.
void blend_backward(const Camera& cam, int64_t n, const BlendInputs& in, const float* transmittance,
                    const int32_t* n_contrib, const BlendGradients& up,
                    const BlendInputGradients& out, int num_threads) {
  const int64_t n_tiles = static_cast<int64_t>(cam.tiles_x()) * cam.tiles_y();
  const int n_ch = blend_channels(in);
  const int C = in.n_features;
  // Whole cache lines per slot: a slot update touches as few lines as possible.
  const int stride = LineAlignedFloats::round_up(kSlotChannels + n_ch);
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
  const PackedGaussians packed(in, n, num_threads);

#pragma omp parallel num_threads(threads)
  {
    const int me = thread_index();
#pragma omp for schedule(static, 1)
    for (int t = 0; t < threads; ++t) std::fill_n(buffers + t * per_buffer, per_buffer, 0.0f);
    BackwardScratch scratch;
    scratch.up_ch.resize(static_cast<size_t>(kTilePixels) * n_ch);
    scratch.d_vals.resize(n_ch);
    for (double& v : scratch.background) v = 0.0;
    float* grads = buffers + me * per_buffer;
#pragma omp for schedule(static, 1)
    for (int64_t tile = 0; tile < n_tiles; ++tile)
      blend_tile_backward(cam, in, packed, transmittance, n_contrib, up, out.geometry_only, tile, stride,
                          grads, scratch);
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
    out.depths[i] = s[kSlotChannels + 3];
    if (out.geometry_only) continue;
    out.opacities[i] = s[kSlotOpacity];
    for (int c = 0; c < 3; ++c) out.colors[3 * i + c] = s[kSlotChannels + c];
    for (int c = 0; c < C; ++c)
      out.features[static_cast<int64_t>(C) * i + c] = s[kSlotChannels + 4 + c];
  }
  if (out.geometry_only) return;
  for (int c = 0; c < 3; ++c) {
    double sum = 0.0;
    for (int t = 0; t < threads; ++t) sum += bg_partial[3 * t + c];
    out.background[c] = static_cast<float>(sum);
  }
}

}  // namespace gs3lam::cpu
