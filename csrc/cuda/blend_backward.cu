#include "../core/blend_backward.h"
#include "blend_common.cuh"
#include "check.cuh"

namespace gs3lam::cuda {

namespace {

// One block per tile, one thread per pixel, back to front over the tile's
// list (the transmittance recovered by division). All threads of a block walk
// the same entries in lockstep, so each Gaussian's gradient is summed across
// the warp with shuffles before one atomicAdd per warp and component.
template <int NC>
__global__ void __launch_bounds__(kBlockPixels)
    blend_backward_kernel(int width, int height, BlendInputs in, const float* transmittance,
                          const int32_t* n_contrib, BlendGradients up, BlendInputGradients out,
                          int f_offset, int f_count, bool base_pass) {
  constexpr int kBatch = batch_size<NC>();
  constexpr int kCh = 4 + NC;
  __shared__ Batch<NC> batch;
  __shared__ int max_last;
  const PixelOfTile pix = pixel_of_block(width, height);
  const int64_t start = in.tile_starts[pix.tile];
  const int64_t p = static_cast<int64_t>(pix.py) * width + pix.px;
  const float px = static_cast<float>(pix.px), py = static_cast<float>(pix.py);
  const int lane = threadIdx.x % 32;

  // Upstream gradient of every blended channel; colour, depth, alpha and the
  // background belong to the base pass only.
  float g[kCh];
#pragma unroll
  for (int c = 0; c < kCh; ++c) g[c] = 0.0f;
  float T_final = 1.0f, alpha_minus_bg = 0.0f;
  int32_t last = 0;
  if (pix.inside) {
    T_final = transmittance[p];
    last = n_contrib[p];
    if (base_pass) {
      for (int c = 0; c < 3; ++c) g[c] = up.color[3 * p + c];
      g[3] = up.depth[p];
      alpha_minus_bg = up.alpha[p] - (g[0] * in.background[0] + g[1] * in.background[1] +
                                      g[2] * in.background[2]);
    }
    const float* gf = up.features + static_cast<int64_t>(in.n_features) * p + f_offset;
#pragma unroll
    for (int c = 0; c < NC; ++c) g[4 + c] = c < f_count ? gf[c] : 0.0f;
  }
  if (base_pass && !out.geometry_only) {
    for (int c = 0; c < 3; ++c) {
      const float s = warp_sum(T_final * g[c] * (pix.inside ? 1.0f : 0.0f));
      if (lane == 0 && s != 0.0f) atomicAdd(out.background + c, s);
    }
  }
  if (threadIdx.x == 0) max_last = 0;
  __syncthreads();
  atomicMax(&max_last, last);
  __syncthreads();

  float T = T_final;
  float acc[kCh];  // blend of the channels behind the current entry
#pragma unroll
  for (int c = 0; c < kCh; ++c) acc[c] = 0.0f;

  for (int64_t stop = max_last; stop > 0; stop -= kBatch) {
    const int64_t first = stop > kBatch ? stop - kBatch : 0;  // list indices [first, stop)
    const int count = static_cast<int>(stop - first);
    __syncthreads();
    if (threadIdx.x < count)
      stage_gaussian<NC>(in, start + first + threadIdx.x, threadIdx.x, f_offset, f_count, batch);
    __syncthreads();
    for (int k = count - 1; k >= 0; --k) {
      const float2 xy = batch.xy[k];
      const float3 cn = batch.conic[k];
      const Sym2 conic{cn.x, cn.y, cn.z};
      const float opacity = batch.opacity[k];
      const float dx = px - xy.x, dy = py - xy.y;
      AlphaSample s{0.0f, 0.0f};
      if (first + k < last) s = gaussian_alpha(opacity, gaussian_power(conic, dx, dy));
      const bool contributes = s.alpha > 0.0f;
      if (!__any_sync(0xffffffffu, contributes)) continue;

      float d_ch[kCh];
      AlphaGradient ag{{0.f, 0.f}, {0.f, 0.f, 0.f}, 0.f};
#pragma unroll
      for (int c = 0; c < kCh; ++c) d_ch[c] = 0.0f;
      if (contributes) {
        const float one_minus = 1.0f - s.alpha;
        T /= one_minus;
        const float w = s.alpha * T;
        float d_alpha = 0.0f;
#pragma unroll
        for (int c = 0; c < kCh; ++c) {
          const float v = batch.ch[k][c];
          d_ch[c] = w * g[c];
          d_alpha += (v - acc[c]) * g[c];
          acc[c] = s.alpha * v + one_minus * acc[c];
        }
        d_alpha = d_alpha * T + alpha_minus_bg * T_final / one_minus;
        ag = alpha_backward(opacity, s.gauss, conic, dx, dy, d_alpha);
      }
      const float grads[6] = {ag.mean2d.x, ag.mean2d.y, ag.conic.a,
                              ag.conic.b,  ag.conic.c,  ag.opacity};
      float r[6];
#pragma unroll
      for (int c = 0; c < 6; ++c) r[c] = warp_sum(grads[c]);
      const int32_t gid = batch.id[k];
      if (out.geometry_only) {  // tracking: only what the pose gradient needs
        const float rd = base_pass ? warp_sum(d_ch[3]) : 0.0f;
        if (lane == 0) {
          for (int c = 0; c < 2; ++c) atomicAdd(out.means2d + 2 * gid + c, r[c]);
          for (int c = 0; c < 3; ++c) atomicAdd(out.conics + 3 * gid + c, r[2 + c]);
          if (base_pass) atomicAdd(out.depths + gid, rd);
        }
        continue;
      }
      float rc[kCh];
#pragma unroll
      for (int c = 0; c < kCh; ++c) rc[c] = (base_pass || c >= 4) ? warp_sum(d_ch[c]) : 0.0f;
      if (lane == 0) {
        atomicAdd(out.means2d + 2 * gid, r[0]);
        atomicAdd(out.means2d + 2 * gid + 1, r[1]);
        atomicAdd(out.conics + 3 * gid, r[2]);
        atomicAdd(out.conics + 3 * gid + 1, r[3]);
        atomicAdd(out.conics + 3 * gid + 2, r[4]);
        atomicAdd(out.opacities + gid, r[5]);
        if (base_pass) {
          for (int c = 0; c < 3; ++c) atomicAdd(out.colors + 3 * gid + c, rc[c]);
          atomicAdd(out.depths + gid, rc[3]);
        }
        float* df = out.features + static_cast<int64_t>(in.n_features) * gid + f_offset;
#pragma unroll
        for (int c = 0; c < NC; ++c)
          if (c < f_count) atomicAdd(df + c, rc[4 + c]);
      }
    }
  }
}

}  // namespace

void blend_backward(int width, int height, const BlendInputs& in, const float* transmittance,
                    const int32_t* n_contrib, const BlendGradients& up,
                    const BlendInputGradients& out, cudaStream_t stream) {
  const int tiles = ((width + kTileSize - 1) / kTileSize) * ((height + kTileSize - 1) / kTileSize);
  const int C = in.n_features;
  for (int f_offset = 0; f_offset == 0 || f_offset < C; f_offset += kMaxChannelsPerPass) {
    const int f_count = C - f_offset < kMaxChannelsPerPass ? C - f_offset : kMaxChannelsPerPass;
    dispatch_channels(f_count, [&](auto nc) {
      blend_backward_kernel<decltype(nc)::value><<<tiles, kBlockPixels, 0, stream>>>(
          width, height, in, transmittance, n_contrib, up, out, f_offset, f_count, f_offset == 0);
    });
    check_launch("blending backward");
  }
}

}  // namespace gs3lam::cuda
