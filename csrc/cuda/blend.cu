#include "../core/blend.h"
#include "blend_common.cuh"
#include "check.cuh"

namespace gs3lam::cuda {

namespace {

// A call whose inputs or intersection capacity failed (BlendInputs::status):
// NaN outputs, no contributors.
__device__ void write_failed_pixel(int width, const PixelOfTile& pix, const BlendOutputs& out,
                                   int n_features, int f_offset, int f_count) {
  const float nan = __int_as_float(0x7fc00000);
  const int64_t p = static_cast<int64_t>(pix.py) * width + pix.px;
  if (f_offset == 0) {
    for (int c = 0; c < 3; ++c) out.color[3 * p + c] = nan;
    out.depth[p] = nan;
    out.transmittance[p] = nan;
    out.alpha[p] = nan;
    out.n_contrib[p] = 0;
  }
  for (int c = 0; c < f_count; ++c)
    out.features[static_cast<int64_t>(n_features) * p + f_offset + c] = nan;
}

// One block per tile, one thread per pixel; the tile's Gaussians are staged
// in shared memory batch by batch, and each warp walks those that can reach
// its pixels front to back.
template <int NC>
__global__ void __launch_bounds__(kBlockPixels)
    blend_forward_kernel(int width, int height, BlendInputs in, BlendOutputs out, int f_offset,
                         int f_count, bool write_base) {
  constexpr int kBatch = batch_size<NC>();
  __shared__ Batch<NC> batch;
  const PixelOfTile pix = pixel_of_block(width, height, in.tile_order);
  if (in.status != nullptr && *in.status != 0) {  // the same word for the whole block
    if (pix.inside) write_failed_pixel(width, pix, out, in.n_features, f_offset, f_count);
    return;
  }
  const int64_t start = in.tile_starts[pix.tile], end = in.tile_starts[pix.tile + 1];
  const float px = static_cast<float>(pix.px), py = static_cast<float>(pix.py);
  const int warp = threadIdx.x / 32;

  float T = 1.0f;
  float acc[4 + NC];
#pragma unroll
  for (int c = 0; c < 4 + NC; ++c) acc[c] = 0.0f;
  int32_t last = 0;
  bool done = !pix.inside;

  for (int64_t first = start; first < end; first += kBatch) {
    // Also the barrier before the batch is overwritten.
    if (__syncthreads_count(done) == kBlockPixels) break;
    const int count = static_cast<int>(min(static_cast<int64_t>(kBatch), end - first));
    stage_batch<NC>(in, first, count, f_offset, f_count, batch);
    __syncthreads();
    const int32_t base = static_cast<int32_t>(first - start);
    // The entries that may reach this warp's pixels, 32 at a time, front to back.
    for (int word = 0; 32 * word < count && !done; ++word) {
      for (uint32_t todo = batch.reach[warp][word]; todo != 0u && !done; todo &= todo - 1u) {
        const int k = 32 * word + __ffs(todo) - 1;
        const float4 g = batch.geom[k];
        const float2 g2 = batch.geom2[k];
        const float alpha =
            gaussian_alpha(g2.y, gaussian_power(Sym2{g.z, g.w, g2.x}, px - g.x, py - g.y)).alpha;
        if (alpha == 0.0f) continue;
        const float next_T = T * (1.0f - alpha);
        if (next_T < kTransmittanceMin) {
          done = true;
          break;
        }
        const float w = alpha * T;
#pragma unroll
        for (int q = 0; q < Batch<NC>::kVecs; ++q) {
          const float4 v = batch.ch[k][q];
          acc[4 * q] += w * v.x;
          acc[4 * q + 1] += w * v.y;
          acc[4 * q + 2] += w * v.z;
          acc[4 * q + 3] += w * v.w;
        }
        T = next_T;
        last = base + k + 1;
      }
    }
  }
  if (!pix.inside) return;
  const int64_t p = static_cast<int64_t>(pix.py) * width + pix.px;
  if (write_base) {
    for (int c = 0; c < 3; ++c) out.color[3 * p + c] = acc[c] + T * in.background[c];
    out.depth[p] = acc[3];
    out.transmittance[p] = T;
    out.alpha[p] = 1.0f - T;
    out.n_contrib[p] = last;
  }
  float* f = out.features + static_cast<int64_t>(in.n_features) * p + f_offset;
  if (whole_vectors<NC>(out.features, in.n_features, f_offset, f_count)) {
#pragma unroll
    for (int q = 0; q < NC / 4; ++q)
      reinterpret_cast<float4*>(f)[q] =
          make_float4(acc[4 + 4 * q], acc[5 + 4 * q], acc[6 + 4 * q], acc[7 + 4 * q]);
  } else {
#pragma unroll
    for (int c = 0; c < NC; ++c)
      if (c < f_count) f[c] = acc[4 + c];
  }
}

}  // namespace

void blend_forward(int width, int height, const BlendInputs& in, const BlendOutputs& out,
                   cudaStream_t stream) {
  const int tiles = ((width + kTileSize - 1) / kTileSize) * ((height + kTileSize - 1) / kTileSize);
  const int C = in.n_features;
  // Channel passes; the first also writes colour, depth and transmittance.
  for (int f_offset = 0; f_offset == 0 || f_offset < C; f_offset += kMaxChannelsPerPass) {
    const int f_count = C - f_offset < kMaxChannelsPerPass ? C - f_offset : kMaxChannelsPerPass;
    dispatch_channels(f_count, [&](auto nc) {
      blend_forward_kernel<decltype(nc)::value><<<tiles, kBlockPixels, 0, stream>>>(
          width, height, in, out, f_offset, f_count, f_offset == 0);
    });
    check_launch("blending");
  }
}

}  // namespace gs3lam::cuda
