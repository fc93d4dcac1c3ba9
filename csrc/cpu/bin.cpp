#include "../core/bin.h"

#include <algorithm>
#include <stdexcept>
#include <vector>

#include "bits.h"
#include "parallel.h"
#include "stages.h"

namespace gs3lam::cpu {

namespace {

struct DepthSortScratch {
  std::vector<uint32_t> keys, keys_tmp;
  std::vector<int32_t> ids_tmp;
};

// Stable LSD radix sort of ids by the bits of their depths, 8 bits a pass; a
// pass whose digit is the same for every key (often the exponent byte) is skipped.
void sort_by_depth(int32_t* ids, int64_t count, const float* depths, DepthSortScratch& s) {
  s.keys.resize(static_cast<size_t>(count));
  s.keys_tmp.resize(static_cast<size_t>(count));
  s.ids_tmp.resize(static_cast<size_t>(count));
  for (int64_t e = 0; e < count; ++e) s.keys[e] = depth_key_bits(depths[ids[e]]);
  int32_t* src_ids = ids;
  int32_t* dst_ids = s.ids_tmp.data();
  uint32_t* src_keys = s.keys.data();
  uint32_t* dst_keys = s.keys_tmp.data();
  for (int shift = 0; shift < 32; shift += 8) {
    int64_t start[257] = {0};
    for (int64_t e = 0; e < count; ++e) ++start[((src_keys[e] >> shift) & 0xffu) + 1];
    if (count == 0 || start[((src_keys[0] >> shift) & 0xffu) + 1] == count) continue;
    for (int d = 0; d < 256; ++d) start[d + 1] += start[d];
    for (int64_t e = 0; e < count; ++e) {
      const int64_t at = start[(src_keys[e] >> shift) & 0xffu]++;
      dst_keys[at] = src_keys[e];
      dst_ids[at] = src_ids[e];
    }
    std::swap(src_keys, dst_keys);
    std::swap(src_ids, dst_ids);
  }
  if (src_ids != ids) std::copy(src_ids, src_ids + count, ids);
}

// Calls fn(tile id) for each tile of a set with width > 0, row by row.
template <typename Fn>
void for_each_tile_in(const Camera& cam, const TileSet& set, Fn&& fn) {
  const int tiles_x = cam.tiles_x();
  for (uint64_t m = set.mask; m != 0u; m &= m - 1u) {
    const int bit = lowest_bit(m);
    fn(set.first_tile + (bit / set.width) * tiles_x + bit % set.width);
  }
}

}  // namespace

// Gaussians are binned in index order (their inputs are read sequentially;
// reading them in depth order, i.e. at random, cost most of this stage), then
// each tile's list is sorted front to back, equal depths by index. Threads own
// contiguous index chunks (static schedule) and write after lower threads, so
// the result does not depend on timing.
void bin_gaussians(int64_t n, const float* means2d, const float* conics, const float* opacities,
                   const float* depths, const int32_t* radii, const int64_t* tiles_touched,
                   const TileSet* tile_sets, const Camera& cam, int64_t n_isect,
                   const TileBins& out, int num_threads) {
  const int64_t n_tiles = static_cast<int64_t>(cam.tiles_x()) * cam.tiles_y();
  // Gaussian i owns entries [first[i], first[i + 1]) of `tiles`.
  std::vector<int64_t> first(static_cast<size_t>(n) + 1, 0);
  for (int64_t i = 0; i < n; ++i) first[i + 1] = first[i] + (radii[i] > 0 ? tiles_touched[i] : 0);
  if (first[n] != n_isect) throw std::runtime_error("bin_gaussians: intersection count mismatch");
  std::vector<int32_t> tiles(static_cast<size_t>(n_isect));
  std::vector<int64_t> counts(static_cast<size_t>(num_threads) * n_tiles, 0);
  bool consistent = true;
#pragma omp parallel num_threads(num_threads) reduction(&& : consistent)
  {
    int64_t* mine = counts.data() + thread_index() * n_tiles;
#pragma omp for schedule(static)
    for (int64_t i = 0; i < n; ++i) {
      if (radii[i] <= 0) continue;
      // The projection counted these very tiles; never write past them.
      int32_t* t = tiles.data() + first[i];
      int32_t* const stop = tiles.data() + first[i + 1];
      const auto list = [&](int tile) {
        if (t == stop) return;
        *t++ = tile;
        ++mine[tile];
      };
      if (tile_sets != nullptr && tile_sets[i].width > 0) {
        for_each_tile_in(cam, tile_sets[i], list);
      } else {
        const Sym2 conic{conics[3 * i], conics[3 * i + 1], conics[3 * i + 2]};
        const Vec2 mean2d{means2d[2 * i], means2d[2 * i + 1]};
        for_each_tile(cam, footprint(cam, mean2d, conic, opacities[i], radii[i]), list);
      }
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
    for (int64_t i = 0; i < n; ++i)
      for (int64_t e = first[i]; e < first[i + 1]; ++e)
        out.sorted_ids[cursor[tiles[e]]++] = static_cast<int32_t>(i);
  }
  // Front to back within each tile; the lists are in index order, so a stable
  // sort by depth breaks ties by index.
#pragma omp parallel num_threads(num_threads)
  {
    DepthSortScratch scratch;
#pragma omp for schedule(dynamic, 4)
    for (int64_t t = 0; t < n_tiles; ++t)
      sort_by_depth(out.sorted_ids + out.tile_starts[t],
                    out.tile_starts[t + 1] - out.tile_starts[t], depths, scratch);
  }
}

}  // namespace gs3lam::cpu
