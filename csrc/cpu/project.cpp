#include "../core/project.h"

#include "../core/bin.h"
#include "stages.h"

namespace gs3lam::cpu {

void project_forward(const GaussianInputs& g, const Camera& cam, const ProjectOutputs& out,
                     int num_threads) {
  const int scale_dim = g.isotropic ? 1 : 3;
#pragma omp parallel for schedule(static) num_threads(num_threads)
  for (int64_t i = 0; i < g.n; ++i) {
    const ProjectedGaussian p = project_gaussian(cam, g.means + 3 * i, g.quats + 4 * i,
                                                 g.scales + scale_dim * i, g.isotropic);
    out.means2d[2 * i] = p.mean2d.x;
    out.means2d[2 * i + 1] = p.mean2d.y;
    out.conics[3 * i] = p.conic.a;
    out.conics[3 * i + 1] = p.conic.b;
    out.conics[3 * i + 2] = p.conic.c;
    out.depths[i] = p.depth;
    out.radii[i] = p.radius;
    out.tiles_touched[i] = tile_rect(cam, p.mean2d, p.radius).count();
  }
}

}  // namespace gs3lam::cpu
