#include <algorithm>
#include <vector>

#include "../core/blend_backward.h"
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

}  // namespace

// Back to front over each tile's list, Gaussians outer and pixels inner, the
// transmittance recovered by division (T_before = T_after / (1 - alpha)).
// Each thread accumulates into its own buffer (static schedule, so the sums
// are deterministic); the buffers are reduced in thread order at the end.
void blend_backward(const Camera& cam, int64_t n, const BlendInputs& in, const float* transmittance,
                    const int32_t* n_contrib, const BlendGradients& up, const BlendInputGradients& out,
                    int num_threads) {
  const int64_t n_tiles = static_cast<int64_t>(cam.tiles_x()) * cam.tiles_y();
  const int n_ch = blend_channels(in);
  const int C = in.n_features;
  const int stride = kSlotChannels + n_ch;
  const double per_thread = static_cast<double>(std::max<int64_t>(n, 1)) * stride * sizeof(float);
  const int threads = std::max(1, std::min(num_threads, static_cast<int>(kBufferBudgetBytes / per_thread)));
  std::vector<float> buffers(static_cast<size_t>(threads) * n * stride, 0.0f);
  std::vector<double> bg_partial(static_cast<size_t>(threads) * 3, 0.0);

#pragma omp parallel num_threads(threads)
  {
    const int me = thread_index();
    float* grads = buffers.data() + static_cast<size_t>(me) * n * stride;
    double bg[3] = {0.0, 0.0, 0.0};
    std::vector<float> up_ch(static_cast<size_t>(kTilePixels) * n_ch);  // dL/d(channel) per pixel
    std::vector<float> acc(static_cast<size_t>(kTilePixels) * n_ch);    // blend of what lies behind
    std::vector<float> vals(n_ch), d_vals(n_ch);
    float T[kTilePixels], T_final[kTilePixels], alpha_minus_bg[kTilePixels];
    int32_t last[kTilePixels];
#pragma omp for schedule(static, 1)
    for (int64_t tile = 0; tile < n_tiles; ++tile) {
      const TileBox b = tile_box(cam, tile);
      std::fill(acc.begin(), acc.end(), 0.0f);
      int32_t max_last = 0;
      for (int p = 0; p < kTilePixels; ++p) last[p] = 0;
      for (int ly = 0; ly < b.h; ++ly)
        for (int lx = 0; lx < b.w; ++lx) {
          const int p = ly * kTileSize + lx;
          const int64_t pix = static_cast<int64_t>(b.y0 + ly) * cam.width + (b.x0 + lx);
          float* g = up_ch.data() + static_cast<size_t>(p) * n_ch;
          for (int c = 0; c < 3; ++c) g[c] = up.color[3 * pix + c];
          g[3] = up.depth[pix];
          for (int c = 0; c < C; ++c) g[4 + c] = up.features[C * pix + c];
          T[p] = T_final[p] = transmittance[pix];
          const float bg_dot = g[0] * in.background[0] + g[1] * in.background[1] + g[2] * in.background[2];
          // color += T_final * bg and alpha = 1 - T_final both depend on every alpha.
          alpha_minus_bg[p] = up.alpha[pix] - bg_dot;
          for (int c = 0; c < 3; ++c) bg[c] += static_cast<double>(T_final[p]) * g[c];
          last[p] = n_contrib[pix];
          max_last = std::max(max_last, last[p]);
        }
      const int64_t begin = in.tile_starts[tile];
      for (int64_t k = max_last - 1; k >= 0; --k) {
        const int32_t gid = in.sorted_ids[begin + k];
        const float u = in.means2d[2 * gid], v = in.means2d[2 * gid + 1];
        const Sym2 conic{in.conics[3 * gid], in.conics[3 * gid + 1], in.conics[3 * gid + 2]};
        const float opacity = in.opacities[gid];
        const LocalRange l = gaussian_range(b, u, v, in.radii[gid]);
        bool touched = false;
        float d_mean[2] = {0.f, 0.f}, d_conic[3] = {0.f, 0.f, 0.f}, d_opacity = 0.f;
        for (int ly = l.ly0; ly < l.ly1; ++ly) {
          const float dy = static_cast<float>(b.y0 + ly) - v;
          for (int lx = l.lx0; lx < l.lx1; ++lx) {
            const int p = ly * kTileSize + lx;
            if (k >= last[p]) continue;
            const float dx = static_cast<float>(b.x0 + lx) - u;
            const float alpha = gaussian_alpha(opacity, gaussian_power(conic, dx, dy));
            if (alpha == 0.0f) continue;
            if (!touched) {
              gather_channels(in, gid, vals.data());
              std::fill(d_vals.begin(), d_vals.end(), 0.0f);
              touched = true;
            }
            const float one_minus = 1.0f - alpha;
            T[p] /= one_minus;
            const float w = alpha * T[p];
            const float* g = up_ch.data() + static_cast<size_t>(p) * n_ch;
            float* a = acc.data() + static_cast<size_t>(p) * n_ch;
            float d_alpha = 0.0f;
            for (int c = 0; c < n_ch; ++c) {
              d_vals[c] += w * g[c];
              d_alpha += (vals[c] - a[c]) * g[c];
              a[c] = alpha * vals[c] + one_minus * a[c];
            }
            d_alpha = d_alpha * T[p] + alpha_minus_bg[p] * T_final[p] / one_minus;
            const AlphaGradient ag = alpha_backward(opacity, conic, dx, dy, d_alpha);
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
        for (int c = 0; c < n_ch; ++c) slot[kSlotChannels + c] += d_vals[c];
      }
    }
    for (int c = 0; c < 3; ++c) bg_partial[3 * me + c] = bg[c];
  }

  // Reduce into thread 0's buffer, in thread order.
#pragma omp parallel for schedule(static) num_threads(num_threads)
  for (int64_t i = 0; i < n; ++i) {
    float* s = buffers.data() + static_cast<size_t>(i) * stride;
    for (int t = 1; t < threads; ++t) {
      const float* slot = buffers.data() + (static_cast<size_t>(t) * n + i) * stride;
      for (int c = 0; c < stride; ++c) s[c] += slot[c];
    }
    out.means2d[2 * i] = s[kSlotMean];
    out.means2d[2 * i + 1] = s[kSlotMean + 1];
    for (int c = 0; c < 3; ++c) out.conics[3 * i + c] = s[kSlotConic + c];
    out.opacities[i] = s[kSlotOpacity];
    for (int c = 0; c < 3; ++c) out.colors[3 * i + c] = s[kSlotChannels + c];
    out.depths[i] = s[kSlotChannels + 3];
    for (int c = 0; c < C; ++c) out.features[static_cast<int64_t>(C) * i + c] = s[kSlotChannels + 4 + c];
  }
  for (int c = 0; c < 3; ++c) {
    double sum = 0.0;
    for (int t = 0; t < threads; ++t) sum += bg_partial[3 * t + c];
    out.background[c] = static_cast<float>(sum);
  }
}

}  // namespace gs3lam::cpu
