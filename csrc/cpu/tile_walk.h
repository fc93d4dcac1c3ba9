// What the CPU blending passes share: the pixel footprint of a tile and of a
// Gaussian inside it, and gathering one Gaussian's blended channels.
#pragma once

#include <algorithm>
#include <cmath>

#include "../core/camera.h"
#include "stages.h"

namespace gs3lam::cpu {

constexpr int kTilePixels = kTileSize * kTileSize;

struct TileBox {
  int x0, y0, w, h;  // first pixel and size (edge tiles are smaller)
};

inline TileBox tile_box(const Camera& cam, int64_t tile) {
  const int tx = static_cast<int>(tile % cam.tiles_x()), ty = static_cast<int>(tile / cam.tiles_x());
  TileBox b;
  b.x0 = tx * kTileSize;
  b.y0 = ty * kTileSize;
  b.w = std::min(kTileSize, cam.width - b.x0);
  b.h = std::min(kTileSize, cam.height - b.y0);
  return b;
}

// Pixels of the tile within `radius` of the mean per axis, as local
// half-open ranges [lx0, lx1) x [ly0, ly1); empty when lx0 >= lx1.
struct LocalRange {
  int lx0, lx1, ly0, ly1;
};

inline LocalRange gaussian_range(const TileBox& b, float u, float v, int radius) {
  const float r = static_cast<float>(radius);
  LocalRange l;
  l.lx0 = static_cast<int>(std::max(std::ceil(u - r) - b.x0, 0.0f));
  l.lx1 = static_cast<int>(std::min(std::floor(u + r) - b.x0 + 1.0f, static_cast<float>(b.w)));
  l.ly0 = static_cast<int>(std::max(std::ceil(v - r) - b.y0, 0.0f));
  l.ly1 = static_cast<int>(std::min(std::floor(v + r) - b.y0 + 1.0f, static_cast<float>(b.h)));
  return l;
}

// Channels blended with the same weights: color (3), depth (1), features (C).
inline int blend_channels(const BlendInputs& in) { return 4 + in.n_features; }

inline void gather_channels(const BlendInputs& in, int32_t g, float* vals) {
  vals[0] = in.colors[3 * g];
  vals[1] = in.colors[3 * g + 1];
  vals[2] = in.colors[3 * g + 2];
  vals[3] = in.depths[g];
  const float* f = in.features + static_cast<int64_t>(in.n_features) * g;
  for (int c = 0; c < in.n_features; ++c) vals[4 + c] = f[c];
}

}  // namespace gs3lam::cpu
