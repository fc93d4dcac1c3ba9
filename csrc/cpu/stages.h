// CPU (OpenMP) implementations of the rasterizer stages. Every pointer is a
// contiguous host buffer; the stage structs (core/stage_io.h) give the shapes.
#pragma once

#include <cstdint>

#include "../core/camera.h"
#include "../core/stage_io.h"

namespace gs3lam::cpu {

void project_forward(const GaussianInputs& g, const Camera& cam, const ProjectOutputs& out,
                     int num_threads);

void project_backward(const GaussianInputs& g, const Camera& cam, const int32_t* radii,
                      const ProjectGradients& up, const ProjectInputGradients& out,
                      int num_threads);

// Per-tile lists of the visible Gaussians, front to back (equal depths by
// index): one sort by depth, then a counting sort by tile.
// Each Gaussian is listed in the tiles its footprint touches (core/bin.h).
// tiles_touched: the projection's count per Gaussian (the same footprint);
// tile_sets: the projection's tile sets, or null (each footprint is walked again).
// pack, when not null: the blend's records to pack meanwhile (blend_forward then
// skips packing), by the threads the depth sort leaves idle; returns the
// InputStatus bits of non-finite opacities, colours or features (0 without pack).
struct PackJob {
  const BlendInputs* in;  // sorted_ids and tile_starts are not read
  float* buffer;          // blend_record_floats(n, C) floats
};
int32_t bin_gaussians(int64_t n, const float* means2d, const float* conics, const float* opacities,
                      const float* depths, const int32_t* radii, const int64_t* tiles_touched,
                      const TileSet* tile_sets, const Camera& cam, int64_t n_isect,
                      const TileBins& out, const PackJob* pack, int num_threads);

// Floats of the packed-record buffer the blend passes share (tile_walk.h).
int64_t blend_record_floats(int64_t n, int n_features);

// Packs the Gaussians' records into packed_buffer (unless binning did,
// packed_by_binning), then blends. Returns the InputStatus bits
// (core/stage_io.h) of non-finite opacities, colours, features or background;
// the outputs are then meaningless.
int32_t blend_forward(const Camera& cam, int64_t n, const BlendInputs& in, float* packed_buffer,
                      bool packed_by_binning, const BlendOutputs& out, int num_threads);

// packed_buffer: as blend_forward() left it for the same inputs.
void blend_backward(const Camera& cam, int64_t n, const BlendInputs& in, float* packed_buffer,
                    const float* transmittance, const int32_t* n_contrib, const BlendGradients& up,
                    const BlendInputGradients& out, int num_threads);

}  // namespace gs3lam::cpu
