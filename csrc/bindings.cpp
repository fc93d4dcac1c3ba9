// pybind11 module gs3lam._C: thin functions over raw pointers and sizes.
// No torch headers and no libtorch link: the Python side passes
// tensor.data_ptr() values and allocates every buffer, so one build works with
// any torch version.
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cstdint>
#include <string>
#include <vector>

#include "core/camera.h"
#include "cpu/parallel.h"
#include "cpu/ssim.h"
#include "cpu/stages.h"
#include "pointers.h"

namespace py = pybind11;
using gs3lam::Camera;

#ifdef GS3LAM_WITH_CUDA
void bind_cuda(py::module_& m);  // cuda/bindings_cuda.cpp
#endif
using gs3lam::bind::as;
using gs3lam::bind::blend_inputs;
using gs3lam::bind::Ptr;
using gs3lam::bind::ssim_images;

namespace {

Camera host_camera(Ptr viewmat, Ptr K, int width, int height, float near_plane, float far_plane) {
  return gs3lam::make_camera(as<const float>(viewmat), as<const float>(K), width, height,
                             near_plane, far_plane);
}

// Stages that only need the image size (binning) get a camera without pose.
Camera image_only_camera(int width, int height) {
  const float identity[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
  const float K[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  return gs3lam::make_camera(identity, K, width, height, 0.0f, 0.0f);
}

std::vector<std::string> backends() {
  std::vector<std::string> names{"cpu"};
#ifdef GS3LAM_WITH_CUDA
  names.push_back("cuda");
#endif
  return names;
}

bool built_with_openmp() {
#ifdef _OPENMP
  return true;
#else
  return false;
#endif
}

}  // namespace

PYBIND11_MODULE(_C, m) {
  m.doc() = "gs3lam native rasterizer stages (raw-pointer interface; use gs3lam.rasterize).";
  m.def("backends", &backends, "Backends this build contains.");
  m.def("built_with_openmp", &built_with_openmp);
  m.def("max_threads", &gs3lam::cpu::max_threads);
  m.attr("tile_size") = gs3lam::kTileSize;

  const auto nogil = py::call_guard<py::gil_scoped_release>();
#ifdef GS3LAM_WITH_CUDA
  bind_cuda(m);
#endif

  m.def(
      "project_forward_cpu",
      [](int64_t n, Ptr means, Ptr quats, Ptr scales, bool isotropic, Ptr opacities, Ptr viewmat,
         Ptr K, int width, int height, float near_plane, float far_plane, Ptr means2d, Ptr conics,
         Ptr depths, Ptr radii, Ptr tiles_touched, Ptr tile_sets, int num_threads) {
        const gs3lam::GaussianInputs g{
            n,         as<const float>(means),    as<const float>(quats), as<const float>(scales),
            isotropic, as<const float>(opacities)};
        const gs3lam::ProjectOutputs out{
            as<float>(means2d), as<float>(conics),          as<float>(depths),
            as<int32_t>(radii), as<int64_t>(tiles_touched), as<gs3lam::TileSet>(tile_sets)};
        gs3lam::cpu::project_forward(
            g, host_camera(viewmat, K, width, height, near_plane, far_plane), out, num_threads);
      },
      nogil);

  m.def(
      "bin_gaussians_cpu",
      [](int64_t n, Ptr means2d, Ptr conics, Ptr opacities, Ptr depths, Ptr radii,
         Ptr tiles_touched, Ptr tile_sets, int width, int height, int64_t n_isect, Ptr sorted_ids,
         Ptr tile_starts, Ptr colors, Ptr features, int n_features, Ptr packed, int num_threads) {
        const gs3lam::TileBins out{as<int32_t>(sorted_ids), as<int64_t>(tile_starts)};
        // packed = 0: nothing to pack meanwhile.
        const gs3lam::BlendInputs in = blend_inputs(means2d, conics, depths, radii, opacities,
                                                    colors, features, n_features, 0, 0, 0);
        const gs3lam::cpu::PackJob job{&in, as<float>(packed)};
        return gs3lam::cpu::bin_gaussians(
            n, as<const float>(means2d), as<const float>(conics), as<const float>(opacities),
            as<const float>(depths), as<const int32_t>(radii), as<const int64_t>(tiles_touched),
            as<const gs3lam::TileSet>(tile_sets), image_only_camera(width, height), n_isect, out,
            packed != 0 ? &job : nullptr, num_threads);
      },
      nogil);

  m.def("blend_record_floats_cpu", &gs3lam::cpu::blend_record_floats,
        "float32 entries of the packed-record buffer that blend_forward_cpu fills and "
        "blend_backward_cpu reads");

  m.def(
      "blend_forward_cpu",
      [](int width, int height, int64_t n, Ptr means2d, Ptr conics, Ptr depths, Ptr radii,
         Ptr opacities, Ptr colors, Ptr features, int n_features, Ptr background, Ptr sorted_ids,
         Ptr tile_starts, Ptr packed, bool packed_by_binning, Ptr out_color, Ptr out_features,
         Ptr out_depth, Ptr out_transmittance, Ptr out_n_contrib, Ptr out_alpha, int num_threads) {
        const gs3lam::BlendInputs in =
            blend_inputs(means2d, conics, depths, radii, opacities, colors, features, n_features,
                         background, sorted_ids, tile_starts);
        const gs3lam::BlendOutputs out{as<float>(out_color),       as<float>(out_features),
                                       as<float>(out_depth),       as<float>(out_transmittance),
                                       as<int32_t>(out_n_contrib), as<float>(out_alpha)};
        return gs3lam::cpu::blend_forward(image_only_camera(width, height), n, in,
                                          as<float>(packed), packed_by_binning, out, num_threads);
      },
      nogil);

  m.def(
      "blend_backward_cpu",
      [](int width, int height, int64_t n, Ptr means2d, Ptr conics, Ptr depths, Ptr radii,
         Ptr opacities, Ptr colors, Ptr features, int n_features, Ptr background, Ptr sorted_ids,
         Ptr tile_starts, Ptr packed, Ptr transmittance, Ptr n_contrib, Ptr up_color,
         Ptr up_features, Ptr up_depth, Ptr up_alpha, Ptr d_means2d, Ptr d_conics, Ptr d_depths,
         Ptr d_opacities, Ptr d_colors, Ptr d_features, Ptr d_background, bool geometry_only,
         int num_threads) {
        const gs3lam::BlendInputs in =
            blend_inputs(means2d, conics, depths, radii, opacities, colors, features, n_features,
                         background, sorted_ids, tile_starts);
        const gs3lam::BlendGradients up{as<const float>(up_color), as<const float>(up_features),
                                        as<const float>(up_depth), as<const float>(up_alpha)};
        const gs3lam::BlendInputGradients out{as<float>(d_means2d),    as<float>(d_conics),
                                              as<float>(d_depths),     as<float>(d_opacities),
                                              as<float>(d_colors),     as<float>(d_features),
                                              as<float>(d_background), geometry_only};
        gs3lam::cpu::blend_backward(image_only_camera(width, height), n, in, as<float>(packed),
                                    as<const float>(transmittance), as<const int32_t>(n_contrib),
                                    up, out, num_threads);
      },
      nogil);

  m.def(
      "project_backward_cpu",
      [](int64_t n, Ptr means, Ptr quats, Ptr scales, bool isotropic, Ptr viewmat, Ptr K, int width,
         int height, float near_plane, float far_plane, Ptr radii, Ptr up_means2d, Ptr up_conics,
         Ptr up_depths, Ptr d_means, Ptr d_quats, Ptr d_scales, Ptr d_viewmat, int num_threads) {
        const gs3lam::GaussianInputs g{n, as<const float>(means), as<const float>(quats),
                                       as<const float>(scales), isotropic};
        const gs3lam::ProjectGradients up{as<const float>(up_means2d), as<const float>(up_conics),
                                          as<const float>(up_depths)};
        const gs3lam::ProjectInputGradients out{as<float>(d_means), as<float>(d_quats),
                                                as<float>(d_scales), as<float>(d_viewmat)};
        gs3lam::cpu::project_backward(g,
                                      host_camera(viewmat, K, width, height, near_plane, far_plane),
                                      as<const int32_t>(radii), up, out, num_threads);
      },
      nogil);

  // The SSIM loss of the SLAM mapping (gs3lam/slam/losses.py), not a rasterizer stage.
  m.def(
      "ssim_forward_cpu",
      [](int height, int width, int channels, Ptr image, Ptr twice_reference, Ptr twice_mean,
         Ptr mean_squared_c1, Ptr variance_c2, Ptr window, int radius, Ptr scratch, Ptr partials,
         int num_threads) {
        return gs3lam::cpu::ssim_forward(
            ssim_images(height, width, channels, image, twice_reference, twice_mean,
                        mean_squared_c1, variance_c2, window, radius),
            as<float>(scratch), as<float>(partials), num_threads);
      },
      nogil);
  m.def(
      "ssim_backward_cpu",
      [](int height, int width, int channels, Ptr image, Ptr twice_reference, Ptr window,
         int radius, Ptr partials, Ptr upstream, Ptr scratch, Ptr grad_image, int num_threads) {
        gs3lam::cpu::ssim_backward(
            ssim_images(height, width, channels, image, twice_reference, 0, 0, 0, window, radius),
            as<const float>(partials), as<const float>(upstream), as<float>(scratch),
            as<float>(grad_image), num_threads);
      },
      nogil);
}
