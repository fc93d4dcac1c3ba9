// Per-Gaussian projection (EWA splatting) and its vector-Jacobian product.
//
// Forward, for a Gaussian with world mean m, unit quaternion q (w, x, y, z)
// and scales s:
//   p = R m + t                   camera-space mean, z = p.z the view depth
//   Sigma = Rq S S^T Rq^T         3D covariance (s^2 I for isotropic Gaussians)
//   J = d(u, v)/dp at p, with x/z and y/z clamped to the widened frustum
//   cov2 = (J R) Sigma (J R)^T + 0.3 I,   conic = cov2^{-1}
//   (u, v) = (fx x / z + cx, fy y / z + cy)
//   radius = ceil(3 sqrt(lambda_max(cov2)))
#pragma once

#include "camera.h"
#include "common.h"

namespace gs3lam {

struct ProjectedGaussian {
  Vec2 mean2d;  // pixel coordinates
  Sym2 conic;   // inverse 2D covariance
  float depth;  // camera-space z
  int radius;   // pixels; 0 means culled
};

GS3LAM_HD Mat3 quat_to_rotmat(float w, float x, float y, float z) {
  Mat3 R;
  R.m[0][0] = 1.f - 2.f * (y * y + z * z);
  R.m[0][1] = 2.f * (x * y - w * z);
  R.m[0][2] = 2.f * (x * z + w * y);
  R.m[1][0] = 2.f * (x * y + w * z);
  R.m[1][1] = 1.f - 2.f * (x * x + z * z);
  R.m[1][2] = 2.f * (y * z - w * x);
  R.m[2][0] = 2.f * (x * z - w * y);
  R.m[2][1] = 2.f * (y * z + w * x);
  R.m[2][2] = 1.f - 2.f * (x * x + y * y);
  return R;
}

// World covariance. `isotropic` uses s0 for all axes and ignores the rotation.
GS3LAM_HD Sym3 covariance_3d(const float* quat, const float* scale, bool isotropic) {
  Sym3 S;
  if (isotropic) {
    const float v = scale[0] * scale[0];
    S = zero_mat3();
    S.m[0][0] = S.m[1][1] = S.m[2][2] = v;
    return S;
  }
  const float w = quat[0], x = quat[1], y = quat[2], z = quat[3];
  const float inv_norm = 1.0f / sqrtf(w * w + x * x + y * y + z * z);
  const Mat3 Rq = quat_to_rotmat(w * inv_norm, x * inv_norm, y * inv_norm, z * inv_norm);
  Mat3 M;  // Rq * diag(s)
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) M.m[r][c] = Rq.m[r][c] * scale[c];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c)
      S.m[r][c] = M.m[r][0] * M.m[c][0] + M.m[r][1] * M.m[c][1] + M.m[r][2] * M.m[c][2];
  return S;
}

// Jacobian of (u, v) with respect to the camera-space mean.
GS3LAM_HD Mat23 projection_jacobian(const Camera& cam, Vec3 p) {
  const float rz = 1.0f / p.z;
  const float rx = clampf(p.x * rz, cam.ratio_x_min(), cam.ratio_x_max());
  const float ry = clampf(p.y * rz, cam.ratio_y_min(), cam.ratio_y_max());
  Mat23 J;
  J.m[0][0] = cam.fx * rz;
  J.m[0][1] = 0.0f;
  J.m[0][2] = -cam.fx * rx * rz;
  J.m[1][0] = 0.0f;
  J.m[1][1] = cam.fy * rz;
  J.m[1][2] = -cam.fy * ry * rz;
  return J;
}

// T Sigma T^T for T = J R (2x3) and symmetric Sigma.
GS3LAM_HD Sym2 project_covariance(const Mat23& T, const Sym3& S) {
  float TS[2][3];
  for (int r = 0; r < 2; ++r)
    for (int c = 0; c < 3; ++c)
      TS[r][c] = T.m[r][0] * S.m[0][c] + T.m[r][1] * S.m[1][c] + T.m[r][2] * S.m[2][c];
  Sym2 out;
  out.a = TS[0][0] * T.m[0][0] + TS[0][1] * T.m[0][1] + TS[0][2] * T.m[0][2];
  out.b = TS[0][0] * T.m[1][0] + TS[0][1] * T.m[1][1] + TS[0][2] * T.m[1][2];
  out.c = TS[1][0] * T.m[1][0] + TS[1][1] * T.m[1][1] + TS[1][2] * T.m[1][2];
  return out;
}

// Culled Gaussians (radius 0, zero mean2d and conic) are those outside the
// depth range, with a zero or non-finite quaternion (NaN covariance), a
// degenerate 2D covariance or a footprint off the image; NaN fails every test.
// Decided by selects after computing everything, with no branch, so that the
// CPU loop over Gaussians vectorises.
GS3LAM_HD ProjectedGaussian project_gaussian(const Camera& cam, const float* mean,
                                             const float* quat, const float* scale,
                                             bool isotropic) {
  const Vec3 p = mul(cam.R, Vec3{mean[0], mean[1], mean[2]}) + cam.t;
  const Sym3 S = covariance_3d(quat, scale, isotropic);
  const Mat23 T = mul(projection_jacobian(cam, p), cam.R);
  Sym2 cov = project_covariance(T, S);
  cov.a += kEwaDilation;
  cov.c += kEwaDilation;
  const float det = cov.a * cov.c - cov.b * cov.b;
  const float inv_det = 1.0f / det;
  const float rz = 1.0f / p.z;
  const Vec2 mean2d{cam.fx * p.x * rz + cam.cx, cam.fy * p.y * rz + cam.cy};
  const float mid = 0.5f * (cov.a + cov.c);
  const float spread = mid * mid - det;
  const float lambda_max = mid + sqrtf(max_of(spread, 0.0f));
  const float r = ceilf(kSigmaExtent * sqrtf(lambda_max));
  // & rather than &&: no short-circuit branches.
  const bool keep = (p.z >= cam.near_plane) & (p.z <= cam.far_plane) & (det > 0.0f) &
                    (mean2d.x + r >= 0.0f) & (mean2d.x - r <= cam.width - 1) &
                    (mean2d.y + r >= 0.0f) & (mean2d.y - r <= cam.height - 1);
  ProjectedGaussian g;
  g.depth = p.z;
  g.radius = keep ? static_cast<int>(min_of(r, 1e6f)) : 0;
  g.mean2d = {keep ? mean2d.x : 0.0f, keep ? mean2d.y : 0.0f};
  g.conic = {keep ? cov.c * inv_det : 0.0f, keep ? -cov.b * inv_det : 0.0f,
             keep ? cov.a * inv_det : 0.0f};
  return g;
}

// Upstream gradients of one projected Gaussian.
struct ProjectedGradient {
  Vec2 mean2d;
  Sym2 conic;  // d/da, d/db, d/dc of the conic (a, b, c)
  float depth;
};

// Gradients produced for the inputs of one Gaussian, plus its share of the
// camera-pose gradient (dL/dR and dL/dt of the world-to-camera transform).
struct ProjectionInputGradient {
  Vec3 mean;
  float quat[4];
  float scale[3];
  Mat3 viewmat_R;
  Vec3 viewmat_t;
};

// VJP of project_gaussian for a Gaussian that was not culled.
GS3LAM_HD ProjectionInputGradient project_gaussian_backward(const Camera& cam, const float* mean,
                                                            const float* quat, const float* scale,
                                                            bool isotropic,
                                                            const ProjectedGradient& up) {
  ProjectionInputGradient out;
  const Vec3 m{mean[0], mean[1], mean[2]};
  const Vec3 p = mul(cam.R, m) + cam.t;
  const float rz = 1.0f / p.z;
  const float rz2 = rz * rz;

  // Recompute the forward quantities.
  float qn[4] = {1.0f, 0.0f, 0.0f, 0.0f};
  float inv_norm = 1.0f;
  Mat3 Rq;
  Sym3 S;
  if (isotropic) {
    S = covariance_3d(quat, scale, true);
  } else {
    inv_norm =
        1.0f / sqrtf(quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2] + quat[3] * quat[3]);
    for (int i = 0; i < 4; ++i) qn[i] = quat[i] * inv_norm;
    Rq = quat_to_rotmat(qn[0], qn[1], qn[2], qn[3]);
    S = covariance_3d(quat, scale, false);
  }
  const Mat23 J = projection_jacobian(cam, p);
  const Mat23 T = mul(J, cam.R);
  Sym2 cov = project_covariance(T, S);
  cov.a += kEwaDilation;
  cov.c += kEwaDilation;
  const float inv_det = 1.0f / (cov.a * cov.c - cov.b * cov.b);
  const float Q[2][2] = {{cov.c * inv_det, -cov.b * inv_det}, {-cov.b * inv_det, cov.a * inv_det}};

  // conic = cov^{-1}:  dL/dcov = -Q G Q with G the symmetric gradient matrix.
  const float G[2][2] = {{up.conic.a, 0.5f * up.conic.b}, {0.5f * up.conic.b, up.conic.c}};
  float QG[2][2], dcov[2][2];
  for (int r = 0; r < 2; ++r)
    for (int c = 0; c < 2; ++c) QG[r][c] = Q[r][0] * G[0][c] + Q[r][1] * G[1][c];
  for (int r = 0; r < 2; ++r)
    for (int c = 0; c < 2; ++c) dcov[r][c] = -(QG[r][0] * Q[0][c] + QG[r][1] * Q[1][c]);

  // cov = T S T^T:  dL/dT = 2 dcov T S,  dL/dS = T^T dcov T.
  float TS[2][3];
  for (int r = 0; r < 2; ++r)
    for (int c = 0; c < 3; ++c)
      TS[r][c] = T.m[r][0] * S.m[0][c] + T.m[r][1] * S.m[1][c] + T.m[r][2] * S.m[2][c];
  Mat23 dT;
  for (int r = 0; r < 2; ++r)
    for (int c = 0; c < 3; ++c) dT.m[r][c] = 2.0f * (dcov[r][0] * TS[0][c] + dcov[r][1] * TS[1][c]);
  float dcov_T[2][3];  // dcov T
  for (int i = 0; i < 2; ++i)
    for (int c = 0; c < 3; ++c) dcov_T[i][c] = dcov[i][0] * T.m[0][c] + dcov[i][1] * T.m[1][c];
  Sym3 dS;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) dS.m[r][c] = T.m[0][r] * dcov_T[0][c] + T.m[1][r] * dcov_T[1][c];

  // T = J R:  dL/dJ = dT R^T,  dL/dR = J^T dT.
  float dJ[2][3];
  for (int r = 0; r < 2; ++r)
    for (int c = 0; c < 3; ++c)
      dJ[r][c] =
          dT.m[r][0] * cam.R.m[c][0] + dT.m[r][1] * cam.R.m[c][1] + dT.m[r][2] * cam.R.m[c][2];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c)
      out.viewmat_R.m[r][c] = J.m[0][r] * dT.m[0][c] + J.m[1][r] * dT.m[1][c];

  // J(p) -> dL/dp; only J00, J02, J11, J12 depend on p. The clamp cuts the
  // x (y) dependence of J02 (J12) outside the widened frustum.
  const float ratio_x = p.x * rz, ratio_y = p.y * rz;
  const bool x_free = (ratio_x >= cam.ratio_x_min()) & (ratio_x <= cam.ratio_x_max());
  const bool y_free = (ratio_y >= cam.ratio_y_min()) & (ratio_y <= cam.ratio_y_max());
  const float rx = clampf(ratio_x, cam.ratio_x_min(), cam.ratio_x_max());
  const float ry = clampf(ratio_y, cam.ratio_y_min(), cam.ratio_y_max());
  Vec3 dp{0.0f, 0.0f, 0.0f};
  // J00 = fx/z, J11 = fy/z
  dp.z += -(cam.fx * dJ[0][0] + cam.fy * dJ[1][1]) * rz2;
  // J02 = -fx rx / z, rx = x / z when free.
  dp.z += cam.fx * rx * rz2 * dJ[0][2];
  dp.z += cam.fy * ry * rz2 * dJ[1][2];
  // Selects, not branches (the CPU loop over Gaussians vectorises).
  dp.x += x_free ? -cam.fx * rz2 * dJ[0][2] : 0.0f;
  dp.z += x_free ? cam.fx * p.x * rz2 * rz * dJ[0][2] : 0.0f;
  dp.y += y_free ? -cam.fy * rz2 * dJ[1][2] : 0.0f;
  dp.z += y_free ? cam.fy * p.y * rz2 * rz * dJ[1][2] : 0.0f;
  // (u, v) = (fx x/z + cx, fy y/z + cy) and the blended depth z.
  dp.x += cam.fx * rz * up.mean2d.x;
  dp.y += cam.fy * rz * up.mean2d.y;
  dp.z += -(cam.fx * p.x * up.mean2d.x + cam.fy * p.y * up.mean2d.y) * rz2 + up.depth;

  // p = R m + t
  out.mean = mul_transposed(cam.R, dp);
  out.viewmat_t = dp;
  for (int r = 0; r < 3; ++r) {
    out.viewmat_R.m[r][0] += (r == 0 ? dp.x : r == 1 ? dp.y : dp.z) * m.x;
    out.viewmat_R.m[r][1] += (r == 0 ? dp.x : r == 1 ? dp.y : dp.z) * m.y;
    out.viewmat_R.m[r][2] += (r == 0 ? dp.x : r == 1 ? dp.y : dp.z) * m.z;
  }

  for (int i = 0; i < 4; ++i) out.quat[i] = 0.0f;
  if (isotropic) {
    // S = s^2 I
    out.scale[0] = 2.0f * scale[0] * (dS.m[0][0] + dS.m[1][1] + dS.m[2][2]);
    out.scale[1] = out.scale[2] = 0.0f;
    return out;
  }
  // S = M M^T, M = Rq diag(s):  dL/dM = 2 dS M.
  Mat3 M, dM;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) M.m[r][c] = Rq.m[r][c] * scale[c];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c)
      dM.m[r][c] =
          2.0f * (dS.m[r][0] * M.m[0][c] + dS.m[r][1] * M.m[1][c] + dS.m[r][2] * M.m[2][c]);
  Mat3 dR;
  for (int c = 0; c < 3; ++c) {
    out.scale[c] = dM.m[0][c] * Rq.m[0][c] + dM.m[1][c] * Rq.m[1][c] + dM.m[2][c] * Rq.m[2][c];
    for (int r = 0; r < 3; ++r) dR.m[r][c] = dM.m[r][c] * scale[c];
  }
  const float w = qn[0], x = qn[1], y = qn[2], z = qn[3];
  const float (*g)[3] = dR.m;
  float dq[4];
  dq[0] =
      2.f * (-z * g[0][1] + y * g[0][2] + z * g[1][0] - x * g[1][2] - y * g[2][0] + x * g[2][1]);
  dq[1] = 2.f * (y * g[0][1] + z * g[0][2] + y * g[1][0] - 2.f * x * g[1][1] - w * g[1][2] +
                 z * g[2][0] + w * g[2][1] - 2.f * x * g[2][2]);
  dq[2] = 2.f * (-2.f * y * g[0][0] + x * g[0][1] + w * g[0][2] + x * g[1][0] + z * g[1][2] -
                 w * g[2][0] + z * g[2][1] - 2.f * y * g[2][2]);
  dq[3] = 2.f * (-2.f * z * g[0][0] - w * g[0][1] + x * g[0][2] + w * g[1][0] - 2.f * z * g[1][1] +
                 y * g[1][2] + x * g[2][0] + y * g[2][1]);
  // Through the normalisation q / |q|.
  const float qdot = qn[0] * dq[0] + qn[1] * dq[1] + qn[2] * dq[2] + qn[3] * dq[3];
  for (int i = 0; i < 4; ++i) out.quat[i] = (dq[i] - qn[i] * qdot) * inv_norm;
  return out;
}

}  // namespace gs3lam
