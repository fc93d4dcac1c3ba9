// The inputs and outputs of every rasterizer stage (raw pointers with their
// shapes), shared by the CPU and CUDA backends, and the per-Gaussian bodies of
// the projection stages, so both backends run the very same code per element.
#pragma once

#include <cstdint>
#include <cstring>

#include "bin.h"
#include "camera.h"
#include "common.h"
#include "project.h"

namespace gs3lam {

// Bits of the input status the forward stages report (CUDA: the projection;
// CPU: the packing of the blend's records, in binning or the blend, and the
// blend for the background), mirrored by INPUT_STATUS_ERRORS in stages.py.
enum InputStatus : int32_t {
  kBadViewmat = 1,    // non-finite, or last row not [0, 0, 0, 1]
  kBadK = 2,          // non-finite, or not [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], fx, fy > 0
  kBadOpacities = 4,  // any NaN or infinite entry
  kBadColors = 8,
  kBadFeatures = 16,
  kBadBackground = 32,
  // CUDA calls given a capacity (no host sync): more tile intersections than it.
  kIntersectionOverflow = 64,
};

// 1 when x is NaN or +-inf: every exponent bit set.
GS3LAM_HD uint32_t non_finite_bit(float x) {
  constexpr uint32_t kExponent = 0x7f800000u;
  uint32_t bits;
  std::memcpy(&bits, &x, sizeof(bits));
  return static_cast<uint32_t>((bits & kExponent) == kExponent);
}

// Whether the count values at v (null: none) are all finite. An integer |, unlike &&
// (or a float sum, which may not be reordered), vectorises on the CPU and lets the GPU
// issue every load at once.
GS3LAM_HD bool all_finite(const float* v, int64_t count) {
  if (v == nullptr) return true;
  uint32_t bad = 0u;
  int64_t k = 0;
#if defined(__CUDA_ARCH__)
  if (reinterpret_cast<uintptr_t>(v) % 16 == 0)  // a feature row, usually: 128-bit loads
    for (; k + 4 <= count; k += 4) {
      const float4 q = *reinterpret_cast<const float4*>(v + k);
      bad |= non_finite_bit(q.x) | non_finite_bit(q.y) | non_finite_bit(q.z) | non_finite_bit(q.w);
    }
#endif
  for (; k < count; ++k) bad |= non_finite_bit(v[k]);
  return bad == 0u;
}

// Inputs of every stage that reads Gaussians.
struct GaussianInputs {
  int64_t n;
  const float* means;   // [N, 3] world
  const float* quats;   // [N, 4] (w, x, y, z), any norm
  const float* scales;  // [N, 3], or [N, 1] when isotropic
  bool isotropic;
  // [N] activated; only the projection forward reads it (which tiles a
  // Gaussian can reach). May be null elsewhere.
  const float* opacities = nullptr;
};

struct ProjectOutputs {
  // The CUDA projection may be given none of these three (all null: rasterize()'s
  // blends read its records instead); the CPU one always writes them.
  float* means2d;                // [N, 2] pixels
  float* conics;                 // [N, 3] inverse 2D covariance (a, b, c)
  float* depths;                 // [N] camera z
  int32_t* radii;                // [N] pixels, 0 = culled
  int64_t* tiles_touched;        // [N]
  TileSet* tile_sets = nullptr;  // [N] or null (CPU): those tiles, for binning
};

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

// Per-tile front-to-back lists (equal depths in Gaussian order).
struct TileBins {
  int32_t* sorted_ids;   // [n_isect] Gaussian index of each tile entry
  int64_t* tile_starts;  // [n_tiles + 1] offsets into sorted_ids
};

// What the blending stages read per Gaussian.
struct BlendInputs {
  // The next five are the CPU's (null on CUDA, whose blends read the records).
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
  // CUDA: [N, 8], what the blends stage of a Gaussian that touches a tile, in
  // one 32-byte record (cuda/stages.h FootprintRecord): its mean2d, conic and
  // depth and the opacity it was projected with. Unused by the CPU.
  const float* records = nullptr;
  // CUDA: [n_isect], each entry's sort key: its tile id above the bits of the
  // warps of the tile it can reach (cuda/warp_layout.cuh); null: every warp
  // walks every entry. Unused by the CPU.
  const uint32_t* entry_keys = nullptr;
  // CUDA: [n_tiles], the order the blend kernels take the tiles in (longest
  // lists first); null = row-major. The CPU schedules its own tiles.
  const int32_t* tile_order = nullptr;
  // CUDA calls given a capacity: the input status word ([1], InputStatus), which
  // they could not check on the host; when it is nonzero every output is NaN
  // (and n_contrib 0, so the backward adds nothing). Null: not read.
  const int32_t* status = nullptr;
};

struct BlendOutputs {
  float* color;          // [H, W, 3]
  float* features;       // [H, W, C]
  float* depth;          // [H, W]
  float* transmittance;  // [H, W] final T
  int32_t* n_contrib;    // [H, W] entries of the tile list up to the last contributor
  float* alpha;          // [H, W] 1 - T, the output rasterize() returns
};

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

// Stores Gaussian i's projected mean, conic and depth.
GS3LAM_HD void store_mean_conic_depth(const ProjectedGaussian& p, const ProjectOutputs& out,
                                      int64_t i) {
  out.means2d[2 * i] = p.mean2d.x;
  out.means2d[2 * i + 1] = p.mean2d.y;
  out.conics[3 * i] = p.conic.a;
  out.conics[3 * i + 1] = p.conic.b;
  out.conics[3 * i + 2] = p.conic.c;
  out.depths[i] = p.depth;
}

// Projects Gaussian i and stores its outputs but the tile count; kIsotropic
// must equal g.isotropic (a constant, so the CPU loop has no branch).
template <bool kIsotropic>
GS3LAM_HD void project_store(const GaussianInputs& g, const Camera& cam, const ProjectOutputs& out,
                             int64_t i) {
  const int scale_dim = kIsotropic ? 1 : 3;
  const ProjectedGaussian p =
      project_gaussian(cam, g.means + 3 * i, g.quats + 4 * i, g.scales + scale_dim * i, kIsotropic);
  store_mean_conic_depth(p, out, i);
  out.radii[i] = p.radius;
}

// The number of tiles Gaussian i's footprint touches, from project_store's outputs.
GS3LAM_HD void count_tiles(const GaussianInputs& g, const Camera& cam, const ProjectOutputs& out,
                           int64_t i) {
  const Vec2 mean2d{out.means2d[2 * i], out.means2d[2 * i + 1]};
  const Sym2 conic{out.conics[3 * i], out.conics[3 * i + 1], out.conics[3 * i + 2]};
  const Footprint f = footprint(cam, mean2d, conic, g.opacities[i], out.radii[i]);
  out.tiles_touched[i] = out.tile_sets != nullptr ? footprint_tile_set(cam, f, out.tile_sets[i])
                                                  : footprint_tile_count(cam, f);
}

// Stores the input gradients of Gaussian i (zeros when it was culled) and adds
// its share of the camera-pose gradient, row-major [3, 4], to pose. kIsotropic
// must equal g.isotropic; pose: anything indexable by 0..11 (a pointer, or
// the CPU's strided rows). A culled Gaussian's gradient is computed too and then
// discarded: no branch, so the CPU loop vectorises.
template <bool kIsotropic, typename Pose>
GS3LAM_HD void project_backward_store(const GaussianInputs& g, const Camera& cam,
                                      const int32_t* radii, const ProjectGradients& up,
                                      const ProjectInputGradients& out, int64_t i, Pose pose) {
  const int scale_dim = kIsotropic ? 1 : 3;
  ProjectedGradient pg;
  pg.mean2d = {up.means2d[2 * i], up.means2d[2 * i + 1]};
  pg.conic = {up.conics[3 * i], up.conics[3 * i + 1], up.conics[3 * i + 2]};
  pg.depth = up.depths[i];
  const ProjectionInputGradient r = project_gaussian_backward(
      cam, g.means + 3 * i, g.quats + 4 * i, g.scales + scale_dim * i, kIsotropic, pg);
  const bool kept = radii[i] > 0;
  float* d_mean = out.means + 3 * i;
  d_mean[0] = kept ? r.mean.x : 0.0f;
  d_mean[1] = kept ? r.mean.y : 0.0f;
  d_mean[2] = kept ? r.mean.z : 0.0f;
  for (int k = 0; k < 4; ++k) out.quats[4 * i + k] = kept ? r.quat[k] : 0.0f;
  for (int k = 0; k < scale_dim; ++k) out.scales[scale_dim * i + k] = kept ? r.scale[k] : 0.0f;
  const float t[3] = {r.viewmat_t.x, r.viewmat_t.y, r.viewmat_t.z};
  for (int row = 0; row < 3; ++row) {
    for (int col = 0; col < 3; ++col) pose[row * 4 + col] += kept ? r.viewmat_R.m[row][col] : 0.0f;
    pose[row * 4 + 3] += kept ? t[row] : 0.0f;
  }
}

template <typename Acc>
GS3LAM_HD void project_backward_one(const GaussianInputs& g, const Camera& cam,
                                    const int32_t* radii, const ProjectGradients& up,
                                    const ProjectInputGradients& out, int64_t i, Acc* pose) {
  if (g.isotropic)
    project_backward_store<true>(g, cam, radii, up, out, i, pose);
  else
    project_backward_store<false>(g, cam, radii, up, out, i, pose);
}

}  // namespace gs3lam
