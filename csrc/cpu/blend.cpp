#include <vector>

#include "../core/blend.h"
#include "tile_walk.h"

namespace gs3lam::cpu {

// One tile at a time, Gaussians outer and pixels inner: each Gaussian's data is
// read once per tile and only the pixels of its footprint are visited.
void blend_forward(const Camera& cam, const BlendInputs& in, const BlendOutputs& out, int num_threads) {
  const int64_t n_tiles = static_cast<int64_t>(cam.tiles_x()) * cam.tiles_y();
  const int n_ch = blend_channels(in);
  const int C = in.n_features;
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<float> acc(static_cast<size_t>(kTilePixels) * n_ch);
    std::vector<float> vals(n_ch);
    float T[kTilePixels];
    int32_t last[kTilePixels];
    bool done[kTilePixels];
#pragma omp for schedule(dynamic, 1)
    for (int64_t tile = 0; tile < n_tiles; ++tile) {
      const TileBox b = tile_box(cam, tile);
      std::fill(acc.begin(), acc.end(), 0.0f);
      for (int p = 0; p < kTilePixels; ++p) {
        T[p] = 1.0f;
        last[p] = 0;
        done[p] = false;
      }
      int active = b.w * b.h;
      const int64_t begin = in.tile_starts[tile], end = in.tile_starts[tile + 1];
      for (int64_t k = begin; k < end && active > 0; ++k) {
        const int32_t g = in.sorted_ids[k];
        const float u = in.means2d[2 * g], v = in.means2d[2 * g + 1];
        const Sym2 conic{in.conics[3 * g], in.conics[3 * g + 1], in.conics[3 * g + 2]};
        const float opacity = in.opacities[g];
        bool gathered = false;
        const LocalRange l = gaussian_range(b, u, v, in.radii[g]);
        for (int ly = l.ly0; ly < l.ly1; ++ly) {
          const float dy = static_cast<float>(b.y0 + ly) - v;
          for (int lx = l.lx0; lx < l.lx1; ++lx) {
            const int p = ly * kTileSize + lx;
            if (done[p]) continue;
            const float dx = static_cast<float>(b.x0 + lx) - u;
            const float alpha = gaussian_alpha(opacity, gaussian_power(conic, dx, dy));
            if (alpha == 0.0f) continue;
            const float next_T = T[p] * (1.0f - alpha);
            if (next_T < kTransmittanceMin) {
              done[p] = true;
              --active;
              continue;
            }
            if (!gathered) {
              gather_channels(in, g, vals.data());
              gathered = true;
            }
            const float w = alpha * T[p];
            float* a = acc.data() + static_cast<size_t>(p) * n_ch;
            for (int c = 0; c < n_ch; ++c) a[c] += w * vals[c];
            T[p] = next_T;
            last[p] = static_cast<int32_t>(k - begin + 1);
          }
        }
      }
      for (int ly = 0; ly < b.h; ++ly)
        for (int lx = 0; lx < b.w; ++lx) {
          const int p = ly * kTileSize + lx;
          const int64_t pix = static_cast<int64_t>(b.y0 + ly) * cam.width + (b.x0 + lx);
          const float* a = acc.data() + static_cast<size_t>(p) * n_ch;
          for (int c = 0; c < 3; ++c) out.color[3 * pix + c] = a[c] + T[p] * in.background[c];
          out.depth[pix] = a[3];
          for (int c = 0; c < C; ++c) out.features[C * pix + c] = a[4 + c];
          out.transmittance[pix] = T[p];
          out.n_contrib[pix] = last[p];
        }
    }
  }
}

}  // namespace gs3lam::cpu
