#include <vector>

#include "../core/project.h"
#include "parallel.h"
#include "stages.h"

namespace gs3lam::cpu {

void project_backward(const GaussianInputs& g, const Camera& cam, const int32_t* radii,
                      const ProjectGradients& up, const ProjectInputGradients& out,
                      int num_threads) {
  const int scale_dim = g.isotropic ? 1 : 3;
  // Per-thread partial pose gradients, summed in thread order afterwards so the
  // result does not depend on timing (static schedule).
  std::vector<double> partial(static_cast<size_t>(num_threads) * 12, 0.0);
#pragma omp parallel num_threads(num_threads)
  {
    double local[12] = {0.0};
#pragma omp for schedule(static)
    for (int64_t i = 0; i < g.n; ++i) {
      float* d_mean = out.means + 3 * i;
      float* d_quat = out.quats + 4 * i;
      float* d_scale = out.scales + scale_dim * i;
      if (radii[i] <= 0) {
        for (int k = 0; k < 3; ++k) d_mean[k] = 0.0f;
        for (int k = 0; k < 4; ++k) d_quat[k] = 0.0f;
        for (int k = 0; k < scale_dim; ++k) d_scale[k] = 0.0f;
        continue;
      }
      ProjectedGradient pg;
      pg.mean2d = {up.means2d[2 * i], up.means2d[2 * i + 1]};
      pg.conic = {up.conics[3 * i], up.conics[3 * i + 1], up.conics[3 * i + 2]};
      pg.depth = up.depths[i];
      const ProjectionInputGradient r = project_gaussian_backward(
          cam, g.means + 3 * i, g.quats + 4 * i, g.scales + scale_dim * i, g.isotropic, pg);
      d_mean[0] = r.mean.x;
      d_mean[1] = r.mean.y;
      d_mean[2] = r.mean.z;
      for (int k = 0; k < 4; ++k) d_quat[k] = r.quat[k];
      for (int k = 0; k < scale_dim; ++k) d_scale[k] = r.scale[k];
      const float t[3] = {r.viewmat_t.x, r.viewmat_t.y, r.viewmat_t.z};
      for (int row = 0; row < 3; ++row) {
        for (int col = 0; col < 3; ++col) local[row * 4 + col] += r.viewmat_R.m[row][col];
        local[row * 4 + 3] += t[row];
      }
    }
    double* mine = partial.data() + 12 * thread_index();
    for (int k = 0; k < 12; ++k) mine[k] = local[k];
  }
  for (int k = 0; k < 16; ++k) out.viewmat[k] = 0.0f;
  for (int k = 0; k < 12; ++k) {
    double sum = 0.0;
    for (int t = 0; t < num_threads; ++t) sum += partial[12 * t + k];
    out.viewmat[k] = static_cast<float>(sum);
  }
}

}  // namespace gs3lam::cpu
