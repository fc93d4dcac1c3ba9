#include "../core/bin.h"

#include <algorithm>
#include <stdexcept>
#include <vector>

#include "parallel.h"
#include "stages.h"

namespace gs3lam::cpu {

void bin_gaussians(int64_t n, const float* means2d, const float* depths, const int32_t* radii,
                   const Camera& cam, int64_t n_isect, const TileBins& out, int num_threads) {
  const int64_t n_tiles = static_cast<int64_t>(cam.tiles_x()) * cam.tiles_y();
  // Counting sort by tile. Each thread owns a contiguous chunk of Gaussians
  // (static schedule) and writes its entries after those of lower threads, so
  // every tile list comes out in Gaussian order, independent of timing.
  std::vector<int64_t> counts(static_cast<size_t>(num_threads) * n_tiles, 0);
  auto rect_of = [&](int64_t i) {
    return tile_rect(cam, Vec2{means2d[2 * i], means2d[2 * i + 1]}, radii[i]);
  };
#pragma omp parallel num_threads(num_threads)
  {
    int64_t* mine = counts.data() + thread_index() * n_tiles;
#pragma omp for schedule(static)
    for (int64_t i = 0; i < n; ++i) {
      const TileRect r = rect_of(i);
      for (int ty = r.y0; ty <= r.y1; ++ty)
        for (int tx = r.x0; tx <= r.x1; ++tx) ++mine[ty * cam.tiles_x() + tx];
    }
  }
  // Exclusive offsets per (tile, thread), tiles major.
  int64_t running = 0;
  for (int64_t t = 0; t < n_tiles; ++t) {
    out.tile_starts[t] = running;
    for (int th = 0; th < num_threads; ++th) {
      const int64_t c = counts[th * n_tiles + t];
      counts[th * n_tiles + t] = running;
      running += c;
    }
  }
  out.tile_starts[n_tiles] = running;
  if (running != n_isect) throw std::runtime_error("bin_gaussians: intersection count mismatch");
#pragma omp parallel num_threads(num_threads)
  {
    int64_t* cursor = counts.data() + thread_index() * n_tiles;
#pragma omp for schedule(static)
    for (int64_t i = 0; i < n; ++i) {
      const TileRect r = rect_of(i);
      for (int ty = r.y0; ty <= r.y1; ++ty)
        for (int tx = r.x0; tx <= r.x1; ++tx)
          out.sorted_ids[cursor[ty * cam.tiles_x() + tx]++] = static_cast<int32_t>(i);
    }
    // Front to back within each tile; equal depths keep Gaussian order.
#pragma omp for schedule(dynamic, 4)
    for (int64_t t = 0; t < n_tiles; ++t) {
      int32_t* begin = out.sorted_ids + out.tile_starts[t];
      int32_t* end = out.sorted_ids + out.tile_starts[t + 1];
      std::sort(begin, end, [depths](int32_t a, int32_t b) {
        const uint32_t ka = depth_key_bits(depths[a]), kb = depth_key_bits(depths[b]);
        return ka < kb || (ka == kb && a < b);
      });
    }
  }
}

}  // namespace gs3lam::cpu
