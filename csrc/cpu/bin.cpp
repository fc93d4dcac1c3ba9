#include "../core/bin.h"

#include <algorithm>
#include <stdexcept>
#include <vector>

#include "bits.h"
#include "parallel.h"
#include "stages.h"
#include "tile_walk.h"

namespace gs3lam::cpu {

namespace {

// Stable LSD radix sort of ids by the bits of their depths, 11 bits a pass
// (three passes; the counts fit in L1), on keys packed with their ids so each
// pass moves one word. All digit counts come from one sweep, and a pass whose
// digit is the same for every key (often the top one) is skipped.
void sort_by_depth(int32_t* ids, int64_t count, const float* depths) {
  constexpr int kDigitBits = 11, kPasses = 3, kDigits = 1 << kDigitBits;
  std::vector<uint64_t> keys(static_cast<size_t>(count)), tmp(static_cast<size_t>(count));
  std::vector<int64_t> starts(static_cast<size_t>(kPasses) * kDigits, 0);
  for (int64_t e = 0; e < count; ++e) {
    const uint32_t bits = depth_key_bits(depths[ids[e]]);
    keys[e] = static_cast<uint64_t>(bits) << 32 | static_cast<uint32_t>(ids[e]);
    for (int p = 0; p < kPasses; ++p)
      ++starts[p * kDigits + (bits >> (p * kDigitBits) & (kDigits - 1))];
  }
  uint64_t* src = keys.data();
  uint64_t* dst = tmp.data();
  for (int p = 0; p < kPasses; ++p) {
    int64_t* start = starts.data() + p * kDigits;
    const int shift = 32 + p * kDigitBits;
    if (count == 0 || start[src[0] >> shift & (kDigits - 1)] == count) continue;
    int64_t running = 0;
    for (int d = 0; d < kDigits; ++d) {
      const int64_t c = start[d];
      start[d] = running;
      running += c;
    }
    for (int64_t e = 0; e < count; ++e) dst[start[src[e] >> shift & (kDigits - 1)]++] = src[e];
    std::swap(src, dst);
  }
  for (int64_t e = 0; e < count; ++e) ids[e] = static_cast<int32_t>(src[e]);
}

constexpr int kPrefetchAhead = 16;

inline void prefetch(const void* p) {
#if defined(__GNUC__) || defined(__clang__)
  __builtin_prefetch(p);
#endif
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

// The visible Gaussians are sorted front to back once (equal depths by index),
// then listed in their tiles in that order, so each tile's list comes out
// sorted (sorting each tile's list instead, about 3x as many keys, made this
// stage 50 % slower). Threads own contiguous chunks of the depth order (static
// schedule) and write after lower threads, so the result does not depend on
// timing.
int32_t bin_gaussians(int64_t n, const float* means2d, const float* conics, const float* opacities,
                      const float* depths, const int32_t* radii, const int64_t* tiles_touched,
                      const TileSet* tile_sets, const Camera& cam, int64_t n_isect,
                      const TileBins& out, const PackJob* pack, int num_threads) {
  const int64_t n_tiles = static_cast<int64_t>(cam.tiles_x()) * cam.tiles_y();
  std::vector<int32_t> order(static_cast<size_t>(n));
  // The Gaussian of depth rank r owns entries [first[r], first[r + 1]) of `tiles`.
  std::vector<int64_t> first;
  int64_t m = 0;
  int32_t status = 0;
  // One thread sorts by depth (a parallel sort was slower); the others pack
  // the blend's records meanwhile, and the sorting thread joins them after.
#pragma omp parallel num_threads(pack != nullptr ? num_threads : 1)
  {
#pragma omp single nowait
    {
      for (int64_t i = 0; i < n; ++i) {  // branch-free: visibility is random in index order
        order[m] = static_cast<int32_t>(i);
        m += radii[i] > 0;
      }
      sort_by_depth(order.data(), m, depths);
      first.assign(static_cast<size_t>(m) + 1, 0);
      for (int64_t r = 0; r < m; ++r) first[r + 1] = first[r] + tiles_touched[order[r]];
    }
    if (pack != nullptr) PackedGaussians::pack_shared(*pack->in, n, pack->buffer, status);
  }
  if (first[m] != n_isect) throw std::runtime_error("bin_gaussians: intersection count mismatch");
  std::vector<int32_t> tiles(static_cast<size_t>(n_isect));
  std::vector<int64_t> counts(static_cast<size_t>(num_threads) * n_tiles, 0);
  bool consistent = true;
#pragma omp parallel num_threads(num_threads) reduction(&& : consistent)
  {
    int64_t* mine = counts.data() + thread_index() * n_tiles;
#pragma omp for schedule(static)
    for (int64_t r = 0; r < m; ++r) {
      // Fetch ahead: depth order is random in memory, and the loop's branches
      // depend on the set, so its loads would not overlap (3x slower).
      if (tile_sets != nullptr && r + kPrefetchAhead < m)
        prefetch(tile_sets + order[r + kPrefetchAhead]);
      const int32_t i = order[r];
      // The projection counted these very tiles; never write past them.
      int32_t* t = tiles.data() + first[r];
      int32_t* const stop = tiles.data() + first[r + 1];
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
    for (int64_t r = 0; r < m; ++r)
      for (int64_t e = first[r]; e < first[r + 1]; ++e)
        out.sorted_ids[cursor[tiles[e]]++] = order[r];
  }
  return status;
}

}  // namespace gs3lam::cpu
