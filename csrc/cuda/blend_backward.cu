#include "../core/blend_backward.h"
#include "blend_common.cuh"
#include "check.cuh"

namespace gs3lam::cuda {

namespace {

// Gradient components per Gaussian, in this order in the warp sums; the
// geometry (what tracking needs) comes first.
constexpr int kGradMean = 0, kGradConic = 2, kGradDepth = 5, kGradOpacity = 6, kGradColor = 7,
              kGradFeature = 10;

constexpr int next_pow2(int v) {
  return v <= 1 ? 1 : 2 * next_pow2((v + 1) / 2);
}

// Where component c of each Gaussian's gradient goes: base + stride * gid
// (base null for a padded feature). Fixed per lane, so found once per thread.
struct GradientTarget {
  float* base;
  int64_t stride;
};

__device__ __forceinline__ GradientTarget gradient_target(const BlendInputs& in,
                                                          const BlendInputGradients& out, int c,
                                                          int f_offset, int f_count) {
  if (c < kGradConic) return {out.means2d + (c - kGradMean), 2};
  if (c < kGradDepth) return {out.conics + (c - kGradConic), 3};
  if (c == kGradDepth) return {out.depths, 1};
  if (c == kGradOpacity) return {out.opacities, 1};
  if (c < kGradFeature) return {out.colors + (c - kGradColor), 3};
  if (c - kGradFeature < f_count)
    return {out.features + f_offset + (c - kGradFeature), in.n_features};
  return {nullptr, 0};
}

// One block per tile, one thread per pixel, back to front over the tile's list
// (the transmittance recovered by division). The threads of a warp walk the
// entries that can reach its pixels in lockstep: each Gaussian's gradient
// components are summed across the warp
// with one reduce-scatter, and the lane holding a component's sum adds it to
// global memory (a fire-and-forget reduction, where float atomics in shared
// memory would be compare-and-swap loops).
// kGeometryOnly (camera tracking) sums mean2d, conic and depth only.
template <int NC, bool kGeometryOnly>
__global__ void __launch_bounds__(kBlockPixels)
    blend_backward_kernel(int width, int height, BlendInputs in, const float* transmittance,
                          const int32_t* n_contrib, BlendGradients up, BlendInputGradients out,
                          int f_offset, int f_count, bool base_pass) {
  constexpr int kBatch = batch_size<NC>();
  constexpr int kCh = 4 + NC;
  constexpr int kGrads = kGeometryOnly ? kGradOpacity : kGradFeature + NC;
  constexpr int kChunk = kGrads >= 32 ? 32 : next_pow2(kGrads);
  constexpr int kPadded = (kGrads + kChunk - 1) / kChunk * kChunk;
  __shared__ Batch<NC, kBatch> batch;
  __shared__ int max_last;
  const PixelOfTile pix = pixel_of_block(width, height, in.tile_order);
  const int64_t start = in.tile_starts[pix.tile];
  const int64_t p = static_cast<int64_t>(pix.py) * width + pix.px;
  const float px = static_cast<float>(pix.px), py = static_cast<float>(pix.py);
  const int warp = threadIdx.x / 32, lane = threadIdx.x % 32;
  // A feature pass has no colour or depth.
  const bool want_color = base_pass && !kGeometryOnly;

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
    if (whole_vectors<NC>(up.features, in.n_features, f_offset, f_count)) {
#pragma unroll
      for (int q = 0; q < NC / 4; ++q) {
        const float4 v = reinterpret_cast<const float4*>(gf)[q];
        g[4 + 4 * q] = v.x;
        g[5 + 4 * q] = v.y;
        g[6 + 4 * q] = v.z;
        g[7 + 4 * q] = v.w;
      }
    } else {
#pragma unroll
      for (int c = 0; c < NC; ++c) g[4 + c] = c < f_count ? gf[c] : 0.0f;
    }
  }
  if (want_color) {
    for (int c = 0; c < 3; ++c) {
      const float s = warp_sum(pix.inside ? T_final * g[c] : 0.0f);
      if (lane == 0 && s != 0.0f) atomicAdd(out.background + c, s);
    }
  }
  if (threadIdx.x == 0) max_last = 0;
  __syncthreads();
  atomicMax(&max_last, last);
  __syncthreads();

  // The component this lane sums in each chunk of the reduce-scatter, and where it goes.
  GradientTarget targets[kPadded / kChunk];
#pragma unroll
  for (int part = 0; part < kPadded / kChunk; ++part) {
    const int c = part * kChunk + reduce_scatter_component<kChunk>(lane);
    targets[part] = lane < kChunk && c < kGrads ? gradient_target(in, out, c, f_offset, f_count)
                                                : GradientTarget{nullptr, 0};
  }

  float T = T_final;
  // g . (blend of the channels behind the current entry): all the backward
  // needs of that blend, so one register instead of kCh.
  float behind = 0.0f;

  for (int64_t stop = max_last; stop > 0; stop -= kBatch) {
    const int64_t first = stop > kBatch ? stop - kBatch : 0;  // list indices [first, stop)
    const int count = static_cast<int>(stop - first);
    __syncthreads();  // every warp is done with the previous batch
    stage_batch<NC>(in, start + first, count, f_offset, f_count, batch);
    __syncthreads();
    // The entries that may reach this warp's pixels, back to front (warp-uniform).
    for (int word = (count - 1) / 32; word >= 0; --word) {
      for (uint32_t todo = batch.reach[warp][word]; todo != 0u;) {
        const int bit = 31 - __clz(todo);
        todo &= ~(1u << bit);
        const int k = 32 * word + bit;
        const float4 geom = batch.geom[k];
        const float2 geom2 = batch.geom2[k];
        const Sym2 conic{geom.z, geom.w, geom2.x};
        const float opacity = geom2.y;
        const float dx = px - geom.x, dy = py - geom.y;
        AlphaSample s{0.0f, 0.0f};
        if (first + k < last) s = gaussian_alpha(opacity, gaussian_power(conic, dx, dy));
        const bool contributes = s.alpha > 0.0f;
        if (!__any_sync(0xffffffffu, contributes)) continue;

        float v[kPadded];
#pragma unroll
        for (int c = 0; c < kPadded; ++c) v[c] = 0.0f;
        if (contributes) {
          const float one_minus = 1.0f - s.alpha;
          // one_minus lies in [0.01, 1): the hardware reciprocal (2 ulp) is enough.
          const float inv_one_minus = __fdividef(1.0f, one_minus);
          T *= inv_one_minus;
          const float w = s.alpha * T;
          float vals_dot_g = 0.0f;
#pragma unroll
          for (int q = 0; q < kCh / 4; ++q) {
            const float4 v = batch.ch[k][q];
            vals_dot_g += v.x * g[4 * q];
            vals_dot_g += v.y * g[4 * q + 1];
            vals_dot_g += v.z * g[4 * q + 2];
            vals_dot_g += v.w * g[4 * q + 3];
          }
          const float d_alpha =
              (vals_dot_g - behind) * T + alpha_minus_bg * T_final * inv_one_minus;
          behind = s.alpha * vals_dot_g + one_minus * behind;
          const AlphaGradient ag = alpha_backward(opacity, s.gauss, conic, dx, dy, d_alpha);
          v[kGradMean] = ag.mean2d.x;
          v[kGradMean + 1] = ag.mean2d.y;
          v[kGradConic] = ag.conic.a;
          v[kGradConic + 1] = ag.conic.b;
          v[kGradConic + 2] = ag.conic.c;
          v[kGradDepth] = w * g[3];
          if (!kGeometryOnly) {
            v[kGradOpacity] = ag.opacity;
#pragma unroll
            for (int c = 0; c < 3; ++c) v[kGradColor + c] = w * g[c];
#pragma unroll
            for (int c = 0; c < NC; ++c) v[kGradFeature + c] = w * g[4 + c];
          }
        }
#pragma unroll
        for (int part = 0; part < kPadded / kChunk; ++part) {
          float chunk[kChunk];
#pragma unroll
          for (int j = 0; j < kChunk; ++j) chunk[j] = v[part * kChunk + j];
          const float sum = warp_reduce_scatter<kChunk>(chunk, lane);
          const GradientTarget& t = targets[part];
          if (t.base != nullptr && sum != 0.0f) {
            float* target = t.base + t.stride * batch.id[k];
            __builtin_assume(__isGlobal(target));  // else a generic atomic, with address checks
            atomicAdd(target, sum);
          }
        }
      }
    }
  }
}

}  // namespace

void blend_backward(int width, int height, const BlendInputs& in, const float* transmittance,
                    const int32_t* n_contrib, const BlendGradients& up,
                    const BlendInputGradients& out, cudaStream_t stream) {
  const auto tiles = static_cast<unsigned>(tile_count(width, height));
  const int C = in.n_features;
  for (int f_offset = 0; f_offset == 0 || f_offset < C; f_offset += kMaxChannelsPerPass) {
    const int f_count = C - f_offset < kMaxChannelsPerPass ? C - f_offset : kMaxChannelsPerPass;
    const bool base = f_offset == 0;
    dispatch_channels(f_count, [&](auto nc) {
      constexpr int NC = decltype(nc)::value;
      if (out.geometry_only)
        blend_backward_kernel<NC, true><<<tiles, kBlockPixels, 0, stream>>>(
            width, height, in, transmittance, n_contrib, up, out, f_offset, f_count, base);
      else
        blend_backward_kernel<NC, false><<<tiles, kBlockPixels, 0, stream>>>(
            width, height, in, transmittance, n_contrib, up, out, f_offset, f_count, base);
    });
    check_launch("blending backward");
  }
}

}  // namespace gs3lam::cuda
