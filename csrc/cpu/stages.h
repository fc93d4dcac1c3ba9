// CPU (OpenMP) implementations of the rasterizer stages. Every pointer is a
// contiguous host buffer; shapes are given where the data enters.
#pragma once

#include <cstdint>

#include "../core/camera.h"

namespace gs3lam::cpu {

// Inputs of every stage that reads Gaussians.
struct GaussianInputs {
  int64_t n;
  const float* means;   // [N, 3] world
  const float* quats;   // [N, 4] (w, x, y, z), any norm
  const float* scales;  // [N, 3], or [N, 1] when isotropic
  bool isotropic;
};

struct ProjectOutputs {
  float* means2d;          // [N, 2] pixels
  float* conics;           // [N, 3] inverse 2D covariance (a, b, c)
  float* depths;           // [N] camera z
  int32_t* radii;          // [N] pixels, 0 = culled
  int64_t* tiles_touched;  // [N]
};

void project_forward(const GaussianInputs& g, const Camera& cam, const ProjectOutputs& out,
                     int num_threads);

// Per-Gaussian gradients reaching the projection from the blending backward.
struct ProjectGradients {
  const float* means2d;  // [N, 2]
  const float* conics;   // [N, 3]
  const float* depths;   // [N]
};

struct ProjectInputGradients {
  float* means;    // [N, 3]
  float* quats;    // [N, 4]
  float* scales;   // [N, 3] or [N, 1]
  float* viewmat;  // [4, 4], row 3 stays zero
};

void project_backward(const GaussianInputs& g, const Camera& cam, const int32_t* radii,
                      const ProjectGradients& up, const ProjectInputGradients& out,
                      int num_threads);

// Per-tile front-to-back lists: counting sort by tile (in Gaussian order),
// then by depth within each tile, ties by Gaussian index.
struct TileBins {
  int32_t* sorted_ids;   // [n_isect] Gaussian index of each tile entry
  int64_t* tile_starts;  // [n_tiles + 1] offsets into sorted_ids
};

void bin_gaussians(int64_t n, const float* means2d, const float* depths, const int32_t* radii,
                   const Camera& cam, int64_t n_isect, const TileBins& out, int num_threads);

// What the blending stages read per Gaussian.
struct BlendInputs {
  const float* means2d;     // [N, 2]
  const float* conics;      // [N, 3]
  const float* depths;      // [N]
  const int32_t* radii;     // [N]
  const float* opacities;   // [N]
  const float* colors;      // [N, 3]
  const float* features;    // [N, C] (may be null when C = 0)
  int n_features;           // C
  const float* background;  // [3]
  const int32_t* sorted_ids;
  const int64_t* tile_starts;
};

struct BlendOutputs {
  float* color;          // [H, W, 3]
  float* features;       // [H, W, C]
  float* depth;          // [H, W]
  float* transmittance;  // [H, W] final T; alpha = 1 - T
  int32_t* n_contrib;    // [H, W] entries of the tile list up to the last contributor
};

void blend_forward(const Camera& cam, const BlendInputs& in, const BlendOutputs& out,
                   int num_threads);

struct BlendGradients {   // upstream, dL/d(output)
  const float* color;     // [H, W, 3]
  const float* features;  // [H, W, C]
  const float* depth;     // [H, W]
  const float* alpha;     // [H, W]
};

struct BlendInputGradients {
  float* means2d;     // [N, 2]
  float* conics;      // [N, 3]
  float* depths;      // [N]
  float* opacities;   // [N]
  float* colors;      // [N, 3]
  float* features;    // [N, C]
  float* background;  // [3]
  // Only means2d, conics and depths are wanted (camera tracking): the others
  // are neither computed nor written.
  bool geometry_only;
};

void blend_backward(const Camera& cam, int64_t n, const BlendInputs& in, const float* transmittance,
                    const int32_t* n_contrib, const BlendGradients& up,
                    const BlendInputGradients& out, int num_threads);

}  // namespace gs3lam::cpu
