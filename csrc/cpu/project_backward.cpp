#include <algorithm>
#include <vector>

#include "clones.h"
#include "parallel.h"
#include "stages.h"

namespace gs3lam::cpu {

namespace {

constexpr int64_t kChunk = 256;  // Gaussians per vectorised run
constexpr int kPoseEntries = 12;

// Gaussian j of a chunk keeps its pose gradient in column j of [12, kChunk]
// floats: entry k at column + k * kChunk.
struct PoseColumn {
  float* column;
  float& operator[](int k) const { return column[k * kChunk]; }
};

// Each Gaussian's pose gradient goes to its own column (with the per-Gaussian
// work in one loop, which vectorises), then the columns are added to pose in
// index order, as a plain loop would have.
template <bool kIsotropic>
GS3LAM_CLONED GS3LAM_FLATTEN void project_backward_chunk(
    const GaussianInputs& g, const Camera& cam, const int32_t* radii, const ProjectGradients& up,
    const ProjectInputGradients& out, int64_t begin, int64_t end, float* columns, double* pose) {
  // (columns is the caller's: with a local array GCC does not vectorise the loop.)
  std::fill_n(columns, kPoseEntries * kChunk, 0.0f);
#pragma omp simd
  for (int64_t i = begin; i < end; ++i)
    project_backward_store<kIsotropic>(g, cam, radii, up, out, i,
                                       PoseColumn{columns + (i - begin)});
  for (int64_t i = begin; i < end; ++i)
    for (int k = 0; k < kPoseEntries; ++k) pose[k] += columns[k * kChunk + (i - begin)];
}

}  // namespace

void project_backward(const GaussianInputs& g, const Camera& cam, const int32_t* radii,
                      const ProjectGradients& up, const ProjectInputGradients& out,
                      int num_threads) {
  // Per-thread partial pose gradients, summed in thread order afterwards so the
  // result does not depend on timing (static schedule).
  std::vector<double> partial(static_cast<size_t>(num_threads) * kPoseEntries, 0.0);
  const int64_t chunks = (g.n + kChunk - 1) / kChunk;
#pragma omp parallel num_threads(num_threads)
  {
    double local[kPoseEntries] = {0.0};
    std::vector<float> columns(kPoseEntries * kChunk);
#pragma omp for schedule(static)
    for (int64_t c = 0; c < chunks; ++c) {
      const int64_t begin = c * kChunk, end = std::min(g.n, begin + kChunk);
      if (g.isotropic)
        project_backward_chunk<true>(g, cam, radii, up, out, begin, end, columns.data(), local);
      else
        project_backward_chunk<false>(g, cam, radii, up, out, begin, end, columns.data(), local);
    }
    double* mine = partial.data() + kPoseEntries * thread_index();
    for (int k = 0; k < kPoseEntries; ++k) mine[k] = local[k];
  }
  for (int k = 0; k < 16; ++k) out.viewmat[k] = 0.0f;
  for (int k = 0; k < kPoseEntries; ++k) {
    double sum = 0.0;
    for (int t = 0; t < num_threads; ++t) sum += partial[kPoseEntries * t + k];
    out.viewmat[k] = static_cast<float>(sum);
  }
}

}  // namespace gs3lam::cpu
