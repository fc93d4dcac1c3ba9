// Turning the integers Python passes (tensor.data_ptr()) back into typed
// pointers and stage structs; shared by the CPU and CUDA bindings.
#pragma once

#include <cstdint>

#include "core/ssim.h"
#include "core/stage_io.h"

namespace gs3lam::bind {

using Ptr = std::uintptr_t;

template <typename T>
T* as(Ptr p) {
  return reinterpret_cast<T*>(p);
}

inline BlendInputs blend_inputs(Ptr means2d, Ptr conics, Ptr depths, Ptr radii, Ptr opacities,
                                Ptr colors, Ptr features, int n_features, Ptr background,
                                Ptr sorted_ids, Ptr tile_starts) {
  return {as<const float>(means2d),      as<const float>(conics),
          as<const float>(depths),       as<const int32_t>(radii),
          as<const float>(opacities),    as<const float>(colors),
          as<const float>(features),     n_features,
          as<const float>(background),   as<const int32_t>(sorted_ids),
          as<const int64_t>(tile_starts)};
}

inline SsimImages ssim_images(int height, int width, int channels, Ptr image, Ptr twice_reference,
                              Ptr twice_mean, Ptr mean_squared_c1, Ptr variance_c2, Ptr window,
                              int radius) {
  return {height,
          width,
          channels,
          as<const float>(image),
          as<const float>(twice_reference),
          as<const float>(twice_mean),
          as<const float>(mean_squared_c1),
          as<const float>(variance_c2),
          as<const float>(window),
          radius};
}

}  // namespace gs3lam::bind
