#include "../core/blend.h"

#include <vector>

#include "tile_walk.h"

namespace gs3lam::cpu {

namespace {

struct ForwardScratch {
  std::vector<float> acc;  // [256, n_ch] blended channels per pixel
  float T[kTilePixels];
  int32_t last[kTilePixels];
  uint32_t row_active[kTileSize];  // bit lx: pixel still taking Gaussians
  GaussianRows rows;               // the current Gaussian's alphas
};

// One tile, Gaussians outer and pixels inner: each Gaussian's data is read once
// per tile. Its alphas are computed row by row, vectorised (evaluate_rows), and
// bit masks then visit only active, contributing pixels.
// kChannels: the channel count when fixed at compile time (with_channel_count).
template <int kChannels>
GS3LAM_CLONED void blend_tile(const Camera& cam, const BlendInputs& in,
                              const PackedGaussians& packed, const BlendOutputs& out, int64_t tile,
                              ForwardScratch& s) {
  const int n_ch = kChannels > 0 ? kChannels : blend_channels(in);
  const int C = in.n_features;
  const TileBox b = tile_box(cam, tile);
  std::fill(s.acc.begin(), s.acc.end(), 0.0f);
  for (int p = 0; p < kTilePixels; ++p) {
    s.T[p] = 1.0f;
    s.last[p] = 0;
  }
  for (int ly = 0; ly < kTileSize; ++ly) s.row_active[ly] = ly < b.h ? (1u << b.w) - 1u : 0u;
  int active = b.w * b.h;
  const int64_t begin = in.tile_starts[tile], end = in.tile_starts[tile + 1];
  for (int64_t k = begin; k < end && active > 0; ++k) {
    if (k + kPrefetchDistance < end) packed.prefetch(in.sorted_ids[k + kPrefetchDistance]);
    const int32_t g = in.sorted_ids[k];
    const TileGaussian tg = load_tile_gaussian(packed, b, g);
    evaluate_rows(b, tg, s.row_active, s.rows);
    for (int ly = tg.range.ly0; ly < tg.range.ly1; ++ly) {
      uint32_t todo = s.row_active[ly] & tg.span;
      if (!todo) continue;
      todo &= s.rows.bits[ly];
      const float* alpha_row = s.rows.alpha[ly];
      while (todo) {
        const int lx = lowest_bit(todo);
        todo &= todo - 1u;
        const int p = ly * kTileSize + lx;
        const float alpha = alpha_row[lx];
        const float next_T = s.T[p] * (1.0f - alpha);
        if (next_T < kTransmittanceMin) {
          s.row_active[ly] &= ~(1u << lx);
          --active;
          continue;
        }
        const float w = alpha * s.T[p];
        add_weighted<kChannels>(s.acc.data() + static_cast<size_t>(p) * n_ch, tg.vals, w, n_ch);
        s.T[p] = next_T;
        s.last[p] = static_cast<int32_t>(k - begin + 1);
      }
    }
  }
  for (int ly = 0; ly < b.h; ++ly)
    for (int lx = 0; lx < b.w; ++lx) {
      const int p = ly * kTileSize + lx;
      const int64_t pix = static_cast<int64_t>(b.y0 + ly) * cam.width + (b.x0 + lx);
      const float* a = s.acc.data() + static_cast<size_t>(p) * n_ch;
      for (int c = 0; c < 3; ++c) out.color[3 * pix + c] = a[c] + s.T[p] * in.background[c];
      out.depth[pix] = a[3];
      for (int c = 0; c < C; ++c) out.features[C * pix + c] = a[4 + c];
      out.transmittance[pix] = s.T[p];
      out.n_contrib[pix] = s.last[p];
    }
}

}  // namespace

int64_t blend_record_floats(int64_t n, int n_features) {
  return PackedGaussians::buffer_floats(n, n_features);
}

void blend_forward(const Camera& cam, int64_t n, const BlendInputs& in, float* packed_buffer,
                   const BlendOutputs& out, int num_threads) {
  const int64_t n_tiles = static_cast<int64_t>(cam.tiles_x()) * cam.tiles_y();
  const PackedGaussians packed = PackedGaussians::pack(in, n, packed_buffer, num_threads);
#pragma omp parallel num_threads(num_threads)
  {
    ForwardScratch scratch;
    scratch.acc.resize(static_cast<size_t>(kTilePixels) * blend_channels(in));
#pragma omp for schedule(dynamic, 1)
    for (int64_t tile = 0; tile < n_tiles; ++tile)
      with_channel_count(blend_channels(in), [&](auto k) {
        blend_tile<decltype(k)::value>(cam, in, packed, out, tile, scratch);
      });
  }
}

}  // namespace gs3lam::cpu
