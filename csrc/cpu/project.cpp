#include "stages.h"

namespace gs3lam::cpu {

void project_forward(const GaussianInputs& g, const Camera& cam, const ProjectOutputs& out,
                     int num_threads) {
#pragma omp parallel for schedule(static) num_threads(num_threads)
  for (int64_t i = 0; i < g.n; ++i) project_one(g, cam, out, i);
}

}  // namespace gs3lam::cpu
