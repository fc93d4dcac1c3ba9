// Assignment of projected Gaussians to 16 x 16 pixel tiles and the sort key
// that orders each tile's list front to back.
#pragma once

#include "camera.h"
#include "common.h"

namespace gs3lam {

// Inclusive tile range [x0, x1] x [y0, y1]; empty when x0 > x1 or y0 > y1.
struct TileRect {
  int x0, y0, x1, y1;
  GS3LAM_HD int count() const { return (x1 < x0 || y1 < y0) ? 0 : (x1 - x0 + 1) * (y1 - y0 + 1); }
};

// Tiles holding a pixel centre within `radius` (per axis) of the 2D mean.
// The 3-sigma ellipse tested per pixel lies inside this square, so the set of
// pixels a Gaussian touches does not depend on the tiling.
GS3LAM_HD TileRect tile_rect(const Camera& cam, Vec2 mean2d, int radius) {
  TileRect rect{0, 0, -1, -1};
  if (radius <= 0) return rect;
  const float r = static_cast<float>(radius);
  const float px0 = fmaxf(ceilf(mean2d.x - r), 0.0f);
  const float px1 = fminf(floorf(mean2d.x + r), static_cast<float>(cam.width - 1));
  const float py0 = fmaxf(ceilf(mean2d.y - r), 0.0f);
  const float py1 = fminf(floorf(mean2d.y + r), static_cast<float>(cam.height - 1));
  if (!(px0 <= px1 && py0 <= py1)) return rect;
  rect.x0 = static_cast<int>(px0) / kTileSize;
  rect.x1 = static_cast<int>(px1) / kTileSize;
  rect.y0 = static_cast<int>(py0) / kTileSize;
  rect.y1 = static_cast<int>(py1) / kTileSize;
  return rect;
}

// Positive floats order like their bit patterns; depths are >= near > 0.
GS3LAM_HD uint32_t depth_key_bits(float depth) {
  union {
    float f;
    uint32_t u;
  } bits;
  bits.f = depth;
  return bits.u;
}

// 64-bit sort key: tile id in the high word, depth bits in the low word.
GS3LAM_HD uint64_t tile_depth_key(uint32_t tile_id, float depth) {
  return (static_cast<uint64_t>(tile_id) << 32) | depth_key_bits(depth);
}

}  // namespace gs3lam
