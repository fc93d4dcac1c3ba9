// pybind11 entry points of the CUDA stages (compiled only with the CUDA
// backend). Same raw-pointer style as the CPU ones, plus the torch stream as
// an integer and the device index the inputs live on.
#include <cuda_runtime.h>
#include <pybind11/pybind11.h>

#include <cstdint>
#include <stdexcept>
#include <string>
#include <tuple>
#include <utility>

#include "../pointers.h"
#include "decoder_ce.h"
#include "ssim.h"
#include "stages.h"

namespace py = pybind11;
using gs3lam::bind::as;
using gs3lam::bind::blend_inputs;
using gs3lam::bind::Ptr;
using gs3lam::bind::ssim_images;

namespace {

cudaStream_t as_stream(Ptr s) {
  return reinterpret_cast<cudaStream_t>(s);
}

// Runs on the inputs' device and restores the caller's current device.
class DeviceGuard {
 public:
  explicit DeviceGuard(int device) {
    cudaGetDevice(&previous_);
    switched_ = device != previous_;
    if (switched_) cudaSetDevice(device);
  }
  ~DeviceGuard() {
    if (switched_) cudaSetDevice(previous_);
  }

 private:
  int previous_ = 0;
  bool switched_ = false;
};

gs3lam::cuda::DeviceCamera device_camera(Ptr viewmat, Ptr K, int width, int height,
                                         float near_plane, float far_plane) {
  return {as<const float>(viewmat), as<const float>(K), width, height, near_plane, far_plane};
}

gs3lam::cuda::DecoderCeInputs decoder_ce_inputs(int64_t pixels, int features, int classes,
                                                Ptr feature, Ptr weight, Ptr bias, Ptr targets) {
  return {pixels,
          features,
          classes,
          as<const float>(feature),
          as<const float>(weight),
          as<const float>(bias),
          as<const int64_t>(targets)};
}

// What both CUDA blends read: a Gaussian's geometry and opacity from its
// projection record, none of the per-array inputs the CPU blends take.
gs3lam::BlendInputs cuda_blend_inputs(Ptr records, Ptr colors, Ptr features, int n_features,
                                      Ptr background, Ptr sorted_ids, Ptr tile_starts) {
  gs3lam::BlendInputs in = blend_inputs(0, 0, 0, 0, 0, colors, features, n_features, background,
                                        sorted_ids, tile_starts);
  in.records = as<const float>(records);
  return in;
}

}  // namespace

void bind_cuda(py::module_& m) {
  namespace cu = gs3lam::cuda;
  const auto nogil = py::call_guard<py::gil_scoped_release>();

  m.def("cuda_architectures", []() { return std::string(GS3LAM_CUDA_ARCHITECTURES); });

  m.def(
      "project_forward_cuda",
      [](int device, Ptr stream, int64_t n, Ptr means, Ptr quats, Ptr scales, bool isotropic,
         Ptr opacities, Ptr colors, Ptr features, int n_features, Ptr background, Ptr viewmat,
         Ptr K, int width, int height, float near_plane, float far_plane, Ptr means2d, Ptr conics,
         Ptr depths, Ptr radii, Ptr tiles_touched, Ptr sort_keys, Ptr sort_ids, Ptr footprints,
         Ptr boxes, Ptr report) {
        if ((means2d == 0) != (conics == 0) || (means2d == 0) != (depths == 0))
          throw std::invalid_argument("project_forward_cuda: means2d, conics, depths: all or none");
        DeviceGuard guard(device);
        const gs3lam::GaussianInputs g{
            n,         as<const float>(means),    as<const float>(quats), as<const float>(scales),
            isotropic, as<const float>(opacities)};
        const cu::AppearanceInputs appearance{as<const float>(colors), as<const float>(features),
                                              n_features, as<const float>(background)};
        const gs3lam::ProjectOutputs out{as<float>(means2d), as<float>(conics), as<float>(depths),
                                         as<int32_t>(radii), as<int64_t>(tiles_touched)};
        cu::project_forward(g, appearance,
                            device_camera(viewmat, K, width, height, near_plane, far_plane), out,
                            {as<uint32_t>(sort_keys), as<int32_t>(sort_ids),
                             as<cu::FootprintRecord>(footprints), as<cu::TileBox>(boxes)},
                            as<cu::ProjectionReport>(report), as_stream(stream));
      },
      nogil);

  m.def("presort_temp_bytes_cuda", [](int64_t n) { return cu::presort_temp_bytes(n); });
  m.def(
      "presort_cuda",
      [](int device, Ptr stream, int64_t n, Ptr tiles_touched, int64_t capacity, Ptr report,
         Ptr keys, Ptr keys_sorted, Ptr ids, Ptr depth_order, Ptr offsets, Ptr temp,
         size_t temp_bytes) {
        DeviceGuard guard(device);
        cu::presort(n, as<const int64_t>(tiles_touched), capacity, as<cu::ProjectionReport>(report),
                    as<const uint32_t>(keys), as<uint32_t>(keys_sorted), as<const int32_t>(ids),
                    as<int32_t>(depth_order), as<int64_t>(offsets), as<void>(temp), temp_bytes,
                    as_stream(stream));
      },
      nogil);
  m.def(
      "read_report_cuda",
      [](int device) {
        DeviceGuard guard(device);
        const cu::PresortReport r = cu::read_report();
        return std::make_tuple(r.n_isect, r.status, r.visible);
      },
      nogil);

  m.def("tile_sort_temp_bytes_cuda", [](int64_t n_isect, int width, int height) {
    return cu::tile_sort_temp_bytes(n_isect, width, height);
  });
  m.def(
      "bin_gaussians_cuda",
      [](int device, Ptr stream, int64_t n, Ptr footprints, Ptr boxes, Ptr depth_order, Ptr offsets,
         int width, int height, int64_t n_isect, Ptr device_count, Ptr keys0, Ptr keys1, Ptr ids0,
         Ptr ids1, Ptr temp, size_t temp_bytes, Ptr tile_starts, Ptr plan, int64_t min_chunk) {
        DeviceGuard guard(device);
        const cudaStream_t s = as_stream(stream);
        const cu::EntryBuffers entries{{as<uint32_t>(keys0), as<uint32_t>(keys1)},
                                       {as<int32_t>(ids0), as<int32_t>(ids1)}};
        const int sorted = cu::bin_entries(
            n, as<const cu::FootprintRecord>(footprints), as<const cu::TileBox>(boxes),
            as<const int32_t>(depth_order), as<const int64_t>(offsets), width, height, n_isect,
            as<const int64_t>(device_count), entries, as<void>(temp), temp_bytes,
            as<int64_t>(tile_starts), s);
        cu::plan_blend(
            width, height, as<const int64_t>(tile_starts), min_chunk,
            cu::blend_plan_at(as<int32_t>(plan), gs3lam::tile_count(width, height), nullptr), s);
        return sorted;  // which pair holds the sorted entries
      },
      nogil);

  m.def("blend_plan_layout_cuda", [](int width, int height) {
    const cu::BlendPlanLayout l = cu::blend_plan_layout(gs3lam::tile_count(width, height));
    return std::make_pair(l.words, l.order_offset);
  });
  m.def("blend_scratch_floats_cuda",
        [](int n_features) { return cu::blend_scratch_floats(n_features); });
  m.def(
      "blend_forward_cuda",
      [](int device, Ptr stream, int width, int height, Ptr records, Ptr colors, Ptr features,
         int n_features, Ptr background, Ptr sorted_ids, Ptr tile_starts, Ptr entry_keys, Ptr plan,
         Ptr scratch, Ptr status, Ptr out_color, Ptr out_features, Ptr out_depth,
         Ptr out_transmittance, Ptr out_n_contrib, Ptr out_alpha) {
        DeviceGuard guard(device);
        const gs3lam::BlendOutputs out{as<float>(out_color),       as<float>(out_features),
                                       as<float>(out_depth),       as<float>(out_transmittance),
                                       as<int32_t>(out_n_contrib), as<float>(out_alpha)};
        gs3lam::BlendInputs in = cuda_blend_inputs(records, colors, features, n_features,
                                                   background, sorted_ids, tile_starts);
        in.entry_keys = as<const uint32_t>(entry_keys);
        in.status = as<const int32_t>(status);
        cu::blend_forward(width, height, in,
                          cu::blend_plan_at(as<int32_t>(plan), gs3lam::tile_count(width, height),
                                            as<float>(scratch)),
                          out, as_stream(stream));
      },
      nogil);

  m.def(
      "blend_backward_cuda",
      [](int device, Ptr stream, int width, int height, Ptr records, Ptr colors, Ptr features,
         int n_features, Ptr background, Ptr sorted_ids, Ptr tile_starts, Ptr entry_keys,
         Ptr tile_order, Ptr transmittance, Ptr n_contrib, Ptr up_color, Ptr up_features,
         Ptr up_depth, Ptr up_alpha, Ptr d_means2d, Ptr d_conics, Ptr d_depths, Ptr d_opacities,
         Ptr d_colors, Ptr d_features, Ptr d_background, bool geometry_only) {
        DeviceGuard guard(device);
        const gs3lam::BlendGradients up{as<const float>(up_color), as<const float>(up_features),
                                        as<const float>(up_depth), as<const float>(up_alpha)};
        const gs3lam::BlendInputGradients out{as<float>(d_means2d),    as<float>(d_conics),
                                              as<float>(d_depths),     as<float>(d_opacities),
                                              as<float>(d_colors),     as<float>(d_features),
                                              as<float>(d_background), geometry_only};
        gs3lam::BlendInputs in = cuda_blend_inputs(records, colors, features, n_features,
                                                   background, sorted_ids, tile_starts);
        in.entry_keys = as<const uint32_t>(entry_keys);
        in.tile_order = as<const int32_t>(tile_order);
        cu::blend_backward(width, height, in, as<const float>(transmittance),
                           as<const int32_t>(n_contrib), up, out, as_stream(stream));
      },
      nogil);

  m.def(
      "project_backward_cuda",
      [](int device, Ptr stream, int64_t n, Ptr means, Ptr quats, Ptr scales, bool isotropic,
         Ptr viewmat, Ptr K, int width, int height, float near_plane, float far_plane, Ptr radii,
         Ptr up_means2d, Ptr up_conics, Ptr up_depths, Ptr d_means, Ptr d_quats, Ptr d_scales,
         Ptr d_viewmat) {
        DeviceGuard guard(device);
        const gs3lam::GaussianInputs g{n, as<const float>(means), as<const float>(quats),
                                       as<const float>(scales), isotropic};
        const gs3lam::ProjectGradients up{as<const float>(up_means2d), as<const float>(up_conics),
                                          as<const float>(up_depths)};
        const gs3lam::ProjectInputGradients out{as<float>(d_means), as<float>(d_quats),
                                                as<float>(d_scales), as<float>(d_viewmat)};
        cu::project_backward(g, device_camera(viewmat, K, width, height, near_plane, far_plane),
                             as<const int32_t>(radii), up, out, as_stream(stream));
      },
      nogil);

  // The SLAM's semantic decoder and cross-entropy, fused (gs3lam/slam/losses.py).
  m.def("decoder_ce_supports_cuda", &cu::decoder_ce_supports);
  m.def(
      "decoder_ce_forward_cuda",
      [](int device, Ptr stream, int64_t pixels, int features, int classes, Ptr feature, Ptr weight,
         Ptr bias, Ptr targets, Ptr ce, Ptr lse) {
        DeviceGuard guard(device);
        const cu::DecoderCeInputs in =
            decoder_ce_inputs(pixels, features, classes, feature, weight, bias, targets);
        cu::decoder_ce_forward(in, as<float>(ce), as<float>(lse), as_stream(stream));
      },
      nogil);
  m.def(
      "decoder_ce_backward_cuda",
      [](int device, Ptr stream, int64_t pixels, int features, int classes, Ptr feature, Ptr weight,
         Ptr bias, Ptr targets, Ptr lse, Ptr upstream, Ptr d_feature, Ptr d_weight, Ptr d_bias) {
        DeviceGuard guard(device);
        const cu::DecoderCeInputs in =
            decoder_ce_inputs(pixels, features, classes, feature, weight, bias, targets);
        cu::decoder_ce_backward(in, as<const float>(lse), as<const float>(upstream),
                                as<float>(d_feature), as<float>(d_weight), as<float>(d_bias),
                                as_stream(stream));
      },
      nogil);

  // The SSIM loss of the SLAM mapping (gs3lam/slam/losses.py), not a rasterizer stage.
  m.attr("ssim_max_radius_cuda") = cu::kSsimMaxRadius;
  m.def("ssim_blocks_cuda", [](int height, int width, int channels) {
    return cu::ssim_blocks(ssim_images(height, width, channels, 0, 0, 0, 0, 0, 0, 0));
  });
  m.def(
      "ssim_forward_cuda",
      [](int device, Ptr stream, int height, int width, int channels, Ptr image,
         Ptr twice_reference, Ptr twice_mean, Ptr mean_squared_c1, Ptr variance_c2, Ptr window,
         int radius, Ptr partials, Ptr block_sums) {
        DeviceGuard guard(device);
        cu::ssim_forward(ssim_images(height, width, channels, image, twice_reference, twice_mean,
                                     mean_squared_c1, variance_c2, window, radius),
                         as<float>(partials), as<float>(block_sums), as_stream(stream));
      },
      nogil);
  m.def(
      "ssim_backward_cuda",
      [](int device, Ptr stream, int height, int width, int channels, Ptr image,
         Ptr twice_reference, Ptr window, int radius, Ptr partials, Ptr upstream, Ptr grad_image) {
        DeviceGuard guard(device);
        cu::ssim_backward(
            ssim_images(height, width, channels, image, twice_reference, 0, 0, 0, window, radius),
            as<const float>(partials), as<const float>(upstream), as<float>(grad_image),
            as_stream(stream));
      },
      nogil);
}
