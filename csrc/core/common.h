// Shared definitions for every backend: the host/device marker, the numerics
// constants of DESIGN §3 and the small fixed-size math types the stages use.
#pragma once

#include <cmath>
#include <cstdint>

#if defined(__CUDACC__)
#define GS3LAM_HD __host__ __device__ __forceinline__
#else
#define GS3LAM_HD inline
#endif

namespace gs3lam {

// Numerics shared by the native backends and gs3lam/rasterizer/reference.py.
// Changing one of them is a change of the rendered image: change both places.
constexpr float kEwaDilation = 0.3f;  // px^2 added to the 2D covariance diagonal
constexpr float kSigmaExtent = 3.0f;  // Gaussians are cut at 3 sigma (Mahalanobis)
constexpr float kMaxPowerCut = -0.5f * kSigmaExtent * kSigmaExtent;
constexpr float kAlphaMax = 0.99f;          // alpha_i = min(0.99, o_i * G_i)
constexpr float kAlphaMin = 1.0f / 255.0f;  // contributions below are skipped
constexpr float kTransmittanceMin = 1e-4f;  // a pixel stops before T falls below this
constexpr float kFrustumMargin = 0.15f;     // x/z, y/z clamp: image extent + 15 % per side
constexpr int kTileSize = 16;               // tiles of 16 x 16 pixels

// Tiles of a width x height image.
GS3LAM_HD int64_t tile_count(int width, int height) {
  return static_cast<int64_t>((width + kTileSize - 1) / kTileSize) *
         ((height + kTileSize - 1) / kTileSize);
}

struct Vec2 {
  float x, y;
};

struct Vec3 {
  float x, y, z;
};

GS3LAM_HD Vec3 operator+(Vec3 a, Vec3 b) {
  return {a.x + b.x, a.y + b.y, a.z + b.z};
}
GS3LAM_HD Vec3 operator*(float s, Vec3 a) {
  return {s * a.x, s * a.y, s * a.z};
}
GS3LAM_HD float dot(Vec3 a, Vec3 b) {
  return a.x * b.x + a.y * b.y + a.z * b.z;
}

// Row-major 3x3 matrix; m[r][c].
struct Mat3 {
  float m[3][3];
};

// Row-major 2x3 matrix (the projection Jacobian and J * W).
struct Mat23 {
  float m[2][3];
};

// Symmetric 2x2 matrix [[a, b], [b, c]].
struct Sym2 {
  float a, b, c;
};

// Symmetric 3x3 matrix stored as its full form (simple, and the stages need it so).
using Sym3 = Mat3;

GS3LAM_HD Vec3 mul(const Mat3& A, Vec3 v) {
  return {A.m[0][0] * v.x + A.m[0][1] * v.y + A.m[0][2] * v.z,
          A.m[1][0] * v.x + A.m[1][1] * v.y + A.m[1][2] * v.z,
          A.m[2][0] * v.x + A.m[2][1] * v.y + A.m[2][2] * v.z};
}

// A^T v
GS3LAM_HD Vec3 mul_transposed(const Mat3& A, Vec3 v) {
  return {A.m[0][0] * v.x + A.m[1][0] * v.y + A.m[2][0] * v.z,
          A.m[0][1] * v.x + A.m[1][1] * v.y + A.m[2][1] * v.z,
          A.m[0][2] * v.x + A.m[1][2] * v.y + A.m[2][2] * v.z};
}

GS3LAM_HD Mat23 mul(const Mat23& A, const Mat3& B) {
  Mat23 C;
  for (int r = 0; r < 2; ++r)
    for (int c = 0; c < 3; ++c)
      C.m[r][c] = A.m[r][0] * B.m[0][c] + A.m[r][1] * B.m[1][c] + A.m[r][2] * B.m[2][c];
  return C;
}

GS3LAM_HD Mat3 zero_mat3() {
  Mat3 Z;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) Z.m[r][c] = 0.0f;
  return Z;
}

// fmaxf / fminf for a second argument that is never NaN (a NaN first argument
// gives the second, as with fmaxf), as selects: x86 has no fmaxf instruction,
// so GCC called libm for each one.
GS3LAM_HD float max_of(float a, float b) {
  return a > b ? a : b;
}
GS3LAM_HD float min_of(float a, float b) {
  return a < b ? a : b;
}

// A product and a sum each rounded on its own, never fused into a multiply-add.
// The tile tests of bin.h run in two CUDA kernels (the projection counts a
// Gaussian's tiles, binning lists them into the slots counted) that must decide
// alike, and nvcc fuses wherever a kernel's code happens to let it. On the host
// these are the plain operators: the CPU projection and binning are built with
// -ffp-contract=off, so their values are what they were.
GS3LAM_HD float mul_unfused(float a, float b) {
#if defined(__CUDA_ARCH__)
  return __fmul_rn(a, b);
#else
  return a * b;
#endif
}
GS3LAM_HD float add_unfused(float a, float b) {
#if defined(__CUDA_ARCH__)
  return __fadd_rn(a, b);
#else
  return a + b;
#endif
}

GS3LAM_HD float clampf(float v, float lo, float hi) {
  return v < lo ? lo : (v > hi ? hi : v);
}

}  // namespace gs3lam
