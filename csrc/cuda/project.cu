#include "../core/bin.h"
#include "../core/project.h"
#include "check.cuh"
#include "stages.h"

namespace gs3lam::cuda {

namespace {

constexpr int kThreads = 256;

__device__ Camera load_camera(const DeviceCamera& c) {
  return make_camera(c.viewmat, c.K, c.width, c.height, c.near_plane, c.far_plane);
}

// Bit 0: viewmat unusable (non-finite, last row not [0, 0, 0, 1]); bit 1: K
// unusable (non-finite, not [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0).
__device__ int32_t camera_status(const DeviceCamera& c) {
  bool view_ok =
      c.viewmat[12] == 0.f && c.viewmat[13] == 0.f && c.viewmat[14] == 0.f && c.viewmat[15] == 1.f;
  for (int i = 0; i < 16; ++i) view_ok = view_ok && isfinite(c.viewmat[i]);
  bool k_ok = c.K[0] > 0.f && c.K[4] > 0.f && c.K[1] == 0.f && c.K[3] == 0.f && c.K[6] == 0.f &&
              c.K[7] == 0.f && c.K[8] == 1.f;
  for (int i = 0; i < 9; ++i) k_ok = k_ok && isfinite(c.K[i]);
  return (view_ok ? 0 : 1) | (k_ok ? 0 : 2);
}

__global__ void project_forward_kernel(GaussianInputs g, DeviceCamera dcam, ProjectOutputs out,
                                       int32_t* status) {
  const int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i == 0) status[0] = camera_status(dcam);
  if (i >= g.n) return;
  project_one(g, load_camera(dcam), out, i);
}

// Per-Gaussian input gradients, and the pose gradient reduced in the block
// (warp shuffles, then shared memory) before one atomicAdd per entry.
__global__ void project_backward_kernel(GaussianInputs g, DeviceCamera dcam, const int32_t* radii,
                                        ProjectGradients up, ProjectInputGradients out) {
  const int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  float pose[12];
  for (int k = 0; k < 12; ++k) pose[k] = 0.f;
  if (i < g.n) project_backward_one(g, load_camera(dcam), radii, up, out, i, pose);
  __shared__ float partial[kThreads / 32][12];
  const int lane = threadIdx.x % 32, warp = threadIdx.x / 32;
  for (int k = 0; k < 12; ++k) {
    const float s = warp_sum(pose[k]);
    if (lane == 0) partial[warp][k] = s;
  }
  __syncthreads();
  if (threadIdx.x < 12) {
    float s = 0.f;
    for (int w = 0; w < kThreads / 32; ++w) s += partial[w][threadIdx.x];
    atomicAdd(out.viewmat + threadIdx.x, s);
  }
}

}  // namespace

void project_forward(const GaussianInputs& g, const DeviceCamera& cam, const ProjectOutputs& out,
                     int32_t* status, cudaStream_t stream) {
  // At least one block, so the camera status is written even for N = 0.
  const int blocks = g.n > 0 ? blocks_for(g.n, kThreads) : 1;
  project_forward_kernel<<<blocks, kThreads, 0, stream>>>(g, cam, out, status);
  check_launch("projection");
}

void project_backward(const GaussianInputs& g, const DeviceCamera& cam, const int32_t* radii,
                      const ProjectGradients& up, const ProjectInputGradients& out,
                      cudaStream_t stream) {
  if (g.n == 0) return;
  project_backward_kernel<<<blocks_for(g.n, kThreads), kThreads, 0, stream>>>(g, cam, radii, up,
                                                                              out);
  check_launch("projection backward");
}

}  // namespace gs3lam::cuda
