#include <vector>

#include "parallel.h"
#include "stages.h"

namespace gs3lam::cpu {

void project_backward(const GaussianInputs& g, const Camera& cam, const int32_t* radii,
                      const ProjectGradients& up, const ProjectInputGradients& out,
                      int num_threads) {
  // Per-thread partial pose gradients, summed in thread order afterwards so the
  // result does not depend on timing (static schedule).
  std::vector<double> partial(static_cast<size_t>(num_threads) * 12, 0.0);
#pragma omp parallel num_threads(num_threads)
  {
    double local[12] = {0.0};
#pragma omp for schedule(static)
    for (int64_t i = 0; i < g.n; ++i) project_backward_one(g, cam, radii, up, out, i, local);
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
