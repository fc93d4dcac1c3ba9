// Assignment of projected Gaussians to 16 x 16 pixel tiles, and the depth
// key that orders each tile's list front to back.
#pragma once

#include "camera.h"
#include "common.h"

namespace gs3lam {

// Inclusive tile range [x0, x1] x [y0, y1]; empty when x0 > x1 or y0 > y1.
struct TileRect {
  int x0, y0, x1, y1;
};

// The pixels a Gaussian can contribute to: q(d) = d^T conic d <= limit for
// d = pixel centre - mean2d, where the limit is the 3-sigma cut (q <= 9) or,
// when tighter, alpha >= 1/255 (opacity * exp(-q / 2) >= 1/255). A Gaussian
// is listed only in the tiles that hold such a pixel: no pixel's value changes,
// but faint and elongated Gaussians leave most of their 3-sigma square.
// Every test errs towards listing (rounding margins), never towards dropping.
struct Footprint {
  Vec2 mean;
  Sym2 conic;
  float limit;     // on q; negative when the Gaussian contributes nowhere
  float px0, px1;  // pixel-centre range of the bounding box, inclusive
  float py0, py1;
  TileRect rect;             // tiles of that box
  float b_over_a, b_over_c;  // where q is smallest along a row (-b dy / a) or a column
};

// Above this opacity alpha >= 1/255 holds on the whole 3-sigma ellipse:
// 255 o exp(-4.5) >= 1 for o >= exp(4.5) / 255 = 0.35301.
constexpr float kOpacityWholeEllipse = 0.353f;

// q bound from the opacity; 1e-3 in log space (0.1 % of alpha) covers the
// rounding of exp in the blend. NaN opacity keeps the 3-sigma cut alone.
GS3LAM_HD float footprint_limit(float opacity) {
  const float sigma_limit = -2.0f * kMaxPowerCut;
  if (!(opacity < kOpacityWholeEllipse)) return sigma_limit;  // most Gaussians: no log
  return min_of(2.0f * (logf(opacity / kAlphaMin) + 1e-3f), sigma_limit);
}

// Per-axis half extent of the ellipse q <= limit (sqrt(limit * cov_xx) with
// cov = conic^-1), never beyond the projection's radius. Unfused arithmetic
// here and below: every kernel that tests a footprint must decide alike.
GS3LAM_HD float footprint_half_extent(float limit, float cov_axis, float radius) {
  const float h = add_unfused(mul_unfused(sqrtf(limit * cov_axis), 1.0001f), 1e-3f);
  return min_of(h, radius);  // NaN (degenerate conic): the radius
}

// Both half extents (x, y) of the ellipse q <= limit.
GS3LAM_HD Vec2 ellipse_half_extents(Sym2 conic, float limit, int radius) {
  const float det = add_unfused(mul_unfused(conic.a, conic.c), -mul_unfused(conic.b, conic.b));
  const float inv_det = 1.0f / det;
  const float r = static_cast<float>(radius);
  return {footprint_half_extent(limit, conic.c * inv_det, r),
          footprint_half_extent(limit, conic.a * inv_det, r)};
}

GS3LAM_HD Footprint footprint(const Camera& cam, Vec2 mean2d, Sym2 conic, float opacity,
                              int radius) {
  Footprint f{mean2d, conic, footprint_limit(opacity), 0, -1, 0, -1, {0, 0, -1, -1}, 0, 0};
  if (radius <= 0 || !(f.limit >= 0.0f)) return f;
  const Vec2 h = ellipse_half_extents(conic, f.limit, radius);
  f.px0 = max_of(ceilf(mean2d.x - h.x), 0.0f);
  f.px1 = min_of(floorf(mean2d.x + h.x), static_cast<float>(cam.width - 1));
  f.py0 = max_of(ceilf(mean2d.y - h.y), 0.0f);
  f.py1 = min_of(floorf(mean2d.y + h.y), static_cast<float>(cam.height - 1));
  if (!(f.px0 <= f.px1 && f.py0 <= f.py1)) return f;
  f.rect = {static_cast<int>(f.px0) / kTileSize, static_cast<int>(f.py0) / kTileSize,
            static_cast<int>(f.px1) / kTileSize, static_cast<int>(f.py1) / kTileSize};
  return f;
}

// q at offset (dx, dy) minus a rounding allowance relative to its terms, <= limit.
GS3LAM_HD bool footprint_within(const Footprint& f, float dx, float dy) {
  const float xx = mul_unfused(f.conic.a * dx, dx), yy = mul_unfused(f.conic.c * dy, dy);
  const float xy = mul_unfused(2.0f * f.conic.b * dx, dy);
  const float q = add_unfused(add_unfused(xx, xy), yy);
  const float allowance = mul_unfused(1e-5f, add_unfused(add_unfused(xx, fabsf(xy)), yy));
  return add_unfused(q, -allowance) <= f.limit;
}

// Whether the ellipse meets the box [x0, x1] x [y0, y1] of pixel centres: the
// minimum of the convex q over the box is at the mean when the box holds it,
// else on a face that faces the mean (moving from any other point of the box
// towards the mean would stay in the box and lower q), where it is a 1-D
// quadratic minimum clamped to the face. Needs b_over_a and b_over_c
// (for_each_tile sets them).
GS3LAM_HD bool footprint_touches(const Footprint& f, float x0, float x1, float y0, float y1) {
  const float dx0 = x0 - f.mean.x, dx1 = x1 - f.mean.x;
  const float dy0 = y0 - f.mean.y, dy1 = y1 - f.mean.y;
  const bool left = dx0 > 0.0f, right = dx1 < 0.0f, above = dy0 > 0.0f, below = dy1 < 0.0f;
  if (!(left || right || above || below)) return true;       // the mean is in the box
  if (!(f.conic.a > 0.0f && f.conic.c > 0.0f)) return true;  // not an ellipse: keep every tile
  if (left || right) {
    const float dx = left ? dx0 : dx1;
    if (footprint_within(f, dx, clampf(-f.b_over_c * dx, dy0, dy1))) return true;
  }
  if (above || below) {
    const float dy = above ? dy0 : dy1;
    if (footprint_within(f, clampf(-f.b_over_a * dy, dx0, dx1), dy)) return true;
  }
  return false;
}

// Boxes of up to this many tiles across and down are listed whole, untested:
// most Gaussians of a SLAM map have one (2 x 2 tiles: 54 % of the visible ones
// in the box-room benchmark), and testing their tiles cost more than the blend
// spends on the few it would drop (3 % more entries listed there; the CPU
// forward is about 4 % faster). No pixel changes either way.
constexpr int kWholeBoxTiles = 2;

// Calls fn(tx, ty) for every tile the footprint touches, row by row, or for
// every tile of a small box (kWholeBoxTiles).
template <typename Fn>
GS3LAM_HD void for_each_tile_xy(Footprint f, Fn&& fn) {
  if (f.rect.x1 - f.rect.x0 < kWholeBoxTiles && f.rect.y1 - f.rect.y0 < kWholeBoxTiles) {
    for (int ty = f.rect.y0; ty <= f.rect.y1; ++ty)
      for (int tx = f.rect.x0; tx <= f.rect.x1; ++tx) fn(tx, ty);
    return;
  }
  f.b_over_a = f.conic.b / f.conic.a;
  f.b_over_c = f.conic.b / f.conic.c;
  for (int ty = f.rect.y0; ty <= f.rect.y1; ++ty) {
    const float y0 = max_of(static_cast<float>(ty * kTileSize), f.py0);
    const float y1 = min_of(static_cast<float>(ty * kTileSize + kTileSize - 1), f.py1);
    for (int tx = f.rect.x0; tx <= f.rect.x1; ++tx) {
      const float x0 = max_of(static_cast<float>(tx * kTileSize), f.px0);
      const float x1 = min_of(static_cast<float>(tx * kTileSize + kTileSize - 1), f.px1);
      if (footprint_touches(f, x0, x1, y0, y1)) fn(tx, ty);
    }
  }
}

// The same, as fn(tile id).
template <typename Fn>
GS3LAM_HD void for_each_tile(const Camera& cam, const Footprint& f, Fn&& fn) {
  const int tiles_x = cam.tiles_x();
  for_each_tile_xy(f, [&](int tx, int ty) { fn(ty * tiles_x + tx); });
}

GS3LAM_HD int64_t footprint_tile_count(const Camera& cam, const Footprint& f) {
  int64_t count = 0;
  for_each_tile(cam, f, [&](int) { ++count; });
  return count;
}

// The tiles for_each_tile visits, kept by the CPU projection so that binning
// need not walk the footprint again: bit (ty - y0) * width + (tx - x0) of the
// tile rect from first_tile = y0 * tiles_x + x0 on. width is 0 when the rect
// has more than 64 tiles (binning then walks it).
struct TileSet {
  uint64_t mask;
  int32_t first_tile;
  int32_t width;
};
// gs3lam/rasterizer/stages.py allocates them as int64 [N, 2].
static_assert(sizeof(TileSet) == 16, "TileSet must be 16 bytes");

constexpr int kTileSetBits = 64;

// The width of the footprint's tile rect when a TileSet holds it (at most 64
// tiles), else 0.
GS3LAM_HD int tile_set_width(const Footprint& f) {
  const int w = f.rect.x1 - f.rect.x0 + 1, h = f.rect.y1 - f.rect.y0 + 1;
  return w > 0 && h > 0 && w * h <= kTileSetBits ? w : 0;
}

// The tile count, and in `mask` those tiles as TileSet::mask has them when the
// rect fits one (else 0).
GS3LAM_HD int64_t footprint_tile_mask(const Camera& cam, const Footprint& f, uint64_t& mask) {
  const int w = tile_set_width(f);
  mask = 0u;
  if (w == 0) return footprint_tile_count(cam, f);
  for_each_tile_xy(
      f, [&](int tx, int ty) { mask |= uint64_t{1} << ((ty - f.rect.y0) * w + (tx - f.rect.x0)); });
  int count = 0;  // of the mask's bits (the walk visits each tile once)
  for (uint64_t bits = mask; bits != 0u; bits &= bits - 1u) ++count;
  return count;
}

// The tile count, and the set of those tiles when it fits.
GS3LAM_HD int64_t footprint_tile_set(const Camera& cam, const Footprint& f, TileSet& set) {
  set.first_tile = f.rect.y0 * cam.tiles_x() + f.rect.x0;
  set.width = tile_set_width(f);
  return footprint_tile_mask(cam, f, set.mask);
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

}  // namespace gs3lam
