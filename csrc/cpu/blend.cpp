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

// Tile rows per 64-bit pixel mask.
constexpr int kRowsPerWord = 64 / kTileSize;
constexpr int kWordPixels = kRowsPerWord * kTileSize;
static_assert(kWordPixels == 64, "a pixel mask word holds whole tile rows");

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
    // Pixels to blend, four rows per 64-bit word (bit = pixel index mod 64):
    // one loop exit, often mispredicted, per four rows rather than per row
    // (one thread, 100k box room: 4 % less blending time).
    const int ly0 = tg.range.ly0, ly1 = tg.range.ly1;
    for (int word = ly0 / kRowsPerWord; word * kRowsPerWord < ly1; ++word) {
      uint64_t todo = 0u;
      for (int r = 0; r < kRowsPerWord; ++r) {
        const int ly = word * kRowsPerWord + r;
        const uint32_t row = ly >= ly0 && ly < ly1 ? s.row_active[ly] & tg.span : 0u;
        todo |= static_cast<uint64_t>(row & s.rows.bits[ly]) << (r * kTileSize);
      }
      for (; todo; todo &= todo - 1u) {
        const int p = word * kWordPixels + lowest_bit(todo);
        const float alpha = s.rows.alpha[p];
        const float next_T = s.T[p] * (1.0f - alpha);
        if (next_T < kTransmittanceMin) {
          s.row_active[p / kTileSize] &= ~(1u << (p % kTileSize));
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
      out.alpha[pix] = 1.0f - s.T[p];
      out.n_contrib[pix] = s.last[p];
    }
}

}  // namespace

int64_t blend_record_floats(int64_t n, int n_features) {
  return PackedGaussians::buffer_floats(n, n_features);
}

int32_t blend_forward(const Camera& cam, int64_t n, const BlendInputs& in, float* packed_buffer,
                      bool packed_by_binning, const BlendOutputs& out, int num_threads) {
  const int64_t n_tiles = static_cast<int64_t>(cam.tiles_x()) * cam.tiles_y();
  int32_t status = all_finite(in.background, 3) ? 0 : kBadBackground;
  if (!packed_by_binning) PackedGaussians::pack(in, n, packed_buffer, num_threads, status);
  const PackedGaussians packed(in, packed_buffer);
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
  return status;
}

}  // namespace gs3lam::cpu
