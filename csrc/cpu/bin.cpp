#include "../core/bin.h"

#include <stdexcept>
#include <vector>

#include "parallel.h"
#include "stages.h"

namespace gs3lam::cpu {

namespace {

// Visible Gaussians ordered front to back, equal depths by index: a stable
// LSD radix sort of the 32 depth bits (8 bits per pass), starting from index
// order.
std::vector<int32_t> visible_by_depth(int64_t n, const float* depths, const int32_t* radii) {
  std::vector<int32_t> ids, tmp;
  ids.reserve(static_cast<size_t>(n));
  for (int64_t i = 0; i < n; ++i)
    if (radii[i] > 0) ids.push_back(static_cast<int32_t>(i));
  tmp.resize(ids.size());
  for (int shift = 0; shift < 32; shift += 8) {
    size_t count[257] = {0};
    for (const int32_t i : ids) ++count[((depth_key_bits(depths[i]) >> shift) & 0xffu) + 1];
    for (int b = 0; b < 256; ++b) count[b + 1] += count[b];
    for (const int32_t i : ids) tmp[count[(depth_key_bits(depths[i]) >> shift) & 0xffu]++] = i;
    ids.swap(tmp);
  }
  return ids;
}

}  // namespace

// One depth sort of the Gaussians, then a counting sort by tile that keeps
// that order: every tile list comes out front to back. Threads own contiguous
// chunks of the depth order (static schedule) and write after lower threads,
// so the result does not depend on timing. Each footprint's tiles are found
// once, kept in depth order, then scattered.
void bin_gaussians(int64_t n, const float* means2d, const float* conics, const float* opacities,
                   const float* depths, const int32_t* radii, const int64_t* tiles_touched,
                   const Camera& cam, int64_t n_isect, const TileBins& out, int num_threads) {
  const int64_t n_tiles = static_cast<int64_t>(cam.tiles_x()) * cam.tiles_y();
  const std::vector<int32_t> order = visible_by_depth(n, depths, radii);
  const int64_t n_visible = static_cast<int64_t>(order.size());
  auto footprint_of = [&](int32_t i) {
    const Sym2 conic{conics[3 * i], conics[3 * i + 1], conics[3 * i + 2]};
    return footprint(cam, Vec2{means2d[2 * i], means2d[2 * i + 1]}, conic, opacities[i], radii[i]);
  };
  // Entry k of the depth order owns tiles [first[k], first[k + 1]) of `tiles`.
  std::vector<int64_t> first(static_cast<size_t>(n_visible) + 1, 0);
  std::vector<int32_t> tiles(static_cast<size_t>(n_isect));
  std::vector<int64_t> counts(static_cast<size_t>(num_threads) * n_tiles, 0);
  for (int64_t k = 0; k < n_visible; ++k) first[k + 1] = first[k] + tiles_touched[order[k]];
  if (first[n_visible] != n_isect)
    throw std::runtime_error("bin_gaussians: intersection count mismatch");
  bool consistent = true;
#pragma omp parallel num_threads(num_threads) reduction(&& : consistent)
  {
    int64_t* mine = counts.data() + thread_index() * n_tiles;
#pragma omp for schedule(static)
    for (int64_t k = 0; k < n_visible; ++k) {
      // The projection counted these very tiles; never write past them.
      int32_t* t = tiles.data() + first[k];
      int32_t* const stop = tiles.data() + first[k + 1];
      for_each_tile(cam, footprint_of(order[k]), [&](int tile) {
        if (t == stop) return;
        *t++ = tile;
        ++mine[tile];
      });
      consistent = consistent && t == stop;
    }
  }
  if (!consistent) throw std::runtime_error("bin_gaussians: tile count mismatch");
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
#pragma omp parallel num_threads(num_threads)
  {
    int64_t* cursor = counts.data() + thread_index() * n_tiles;
#pragma omp for schedule(static)
    for (int64_t k = 0; k < n_visible; ++k)
      for (int64_t e = first[k]; e < first[k + 1]; ++e)
        out.sorted_ids[cursor[tiles[e]]++] = order[k];
  }
}

}  // namespace gs3lam::cpu
