#include <algorithm>

#include "clones.h"
#include "stages.h"

namespace gs3lam::cpu {

namespace {

// Gaussians per task: a vectorised run of projections, then their tile counts.
constexpr int64_t kChunk = 256;

// project_gaussian has no branches, so this loop runs 8 Gaussians per AVX2
// vector; the tile walk of each footprint stays scalar.
GS3LAM_CLONED GS3LAM_FLATTEN void project_chunk(const GaussianInputs& g, const Camera& cam,
                                                const ProjectOutputs& out, int64_t begin,
                                                int64_t end) {
  // The isotropic test hoisted out of the loop, which then has no branch at all.
  if (g.isotropic) {
#pragma omp simd
    for (int64_t i = begin; i < end; ++i) project_store<true>(g, cam, out, i);
  } else {
#pragma omp simd
    for (int64_t i = begin; i < end; ++i) project_store<false>(g, cam, out, i);
  }
  for (int64_t i = begin; i < end; ++i) count_tiles(g, cam, out, i);
}

}  // namespace

void project_forward(const GaussianInputs& g, const Camera& cam, const ProjectOutputs& out,
                     int num_threads) {
  const int64_t chunks = (g.n + kChunk - 1) / kChunk;
#pragma omp parallel for schedule(static) num_threads(num_threads)
  for (int64_t c = 0; c < chunks; ++c)
    project_chunk(g, cam, out, c * kChunk, std::min(g.n, (c + 1) * kChunk));
}

}  // namespace gs3lam::cpu
